<!-- The pooled taxi: 6 seats (SUMO does not enforce personCapacity for taxis; the controller does).
     Dwell matches the controller's model for single-passenger stops: a pickup stop lasts 60 s
     (boarding happens within it), a drop-off stop 50 s plus 10 s alighting (boardingDuration). -->
<additional>
    <vType id="taxi" vClass="taxi" personCapacity="6" boardingDuration="10" color="1,0.85,0">
        <param key="has.taxi.device" value="true"/>
        <param key="device.taxi.pickUpDuration" value="60"/>
        <param key="device.taxi.dropOffDuration" value="50"/>
    </vType>
</additional>
