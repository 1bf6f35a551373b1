<!-- Background cars: driven like the taxis (no dawdling, every car at the limit), so that a lone
     car realises the free-flow link times the speeds are calibrated to, and all the extra time in a
     busy hour comes from the other vehicles. No FCD device: the run's FCD output is the fleet's.
     timeToTeleport: a background car standing 300 s at a junction is in a gridlock and jumps ahead
     (SUMO's default rule), while taxis never teleport (the run's global setting), as a jump would
     skip their stops. -->
<additional>
    <vType id="background" vClass="passenger" color="0.6,0.6,0.6"
           carFollowModel="Krauss" sigma="0" speedFactor="1" speedDev="0" accel="2.6" decel="4.5" timeToTeleport="300">
        <param key="has.fcd.device" value="false"/>
    </vType>
</additional>
