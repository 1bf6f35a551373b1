<!-- The pooled taxi: 6 seats (personCapacity must equal the service capacity: SUMO lets waiting passengers board up to it).
     Dwell matches the controller's model for single-passenger stops: a pickup stop lasts 60 s
     (boarding happens within it), a drop-off stop 50 s plus 10 s alighting (boardingDuration).

     Car following, chosen so that the link speed is the one calibration knob (see
     `python -m ridepool_sumo.scenario calibrate`): the data's link times are already means over
     real traffic, signals and driver behaviour, so a taxi alone must realise them exactly.
     - sigma="0": no Krauss dawdling. SUMO's default 0.5 made taxis drive at 0.82-0.86 of the
       limit even mid-link, a random loss on top of times that already contain every loss.
     - speedFactor="1" speedDev="0": every taxi drives the limit (SUMO's default draws each
       vehicle's factor from N(1, 0.1)), so one taxi's leg time is every taxi's.
     - accel 2.6 / decel 4.5 m/s^2 (SUMO's passenger-car defaults, typical of urban driving): the
       time lost braking into and pulling out of a stop is real and is modelled by the planner
       as a calibrated per-leg term, not hidden in link speeds. -->
<additional>
    <vType id="taxi" vClass="taxi" personCapacity="6" boardingDuration="10" color="1,0.85,0"
           carFollowModel="Krauss" sigma="0" speedFactor="1" speedDev="0" accel="2.6" decel="4.5">
        <param key="has.taxi.device" value="true"/>
        <param key="device.taxi.pickUpDuration" value="60"/>
        <param key="device.taxi.dropOffDuration" value="50"/>
    </vType>
</additional>
