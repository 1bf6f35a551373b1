<!-- Background cars as in manhattan-background (no dawdling, every car at the limit, no FCD
     device, timeToTeleport 300 s), plus SUMO's rerouting device: each car is routed at departure
     by the current travel times (SUMO's moving average of every link's speed over the last 180 s)
     rather than by free-flow times, and reconsiders its route every 120 s on the way. Taxis have no
     such device: SUMO routes them by the planner's link times (edge.adaptTraveltime), which the
     device's averages do not touch. -->
<additional>
    <vType id="background" vClass="passenger" color="0.6,0.6,0.6"
           carFollowModel="Krauss" sigma="0" speedFactor="1" speedDev="0" accel="2.6" decel="4.5" timeToTeleport="300">
        <param key="has.fcd.device" value="false"/>
        <param key="has.rerouting.device" value="true"/>
        <param key="device.rerouting.period" value="120"/>
    </vType>
</additional>
