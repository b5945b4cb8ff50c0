<?xml version="1.0"?>
<!--
  swarmtrack private MAVLink dialect: the radar measurement of the emulated UAVs and the
  simulator channel (truth for evaluation, lockstep clock).

  Message ids 59800-59809. Allocated blocks in the MAVLink registry (pymavlink 2.4.50 all.xml):
  common 0-10000 (+12900-12999), ASLUAV 8000-8999, uAvionix 10001-10999, loweheiser
  10150-10199, ardupilotmega 11000-11999, test/python_array_test 17000-17199,
  icarous 42000-42999, cubepilot/Herelink 50000-50099, csAirLink 52000-52099 (the registry's
  "next range to allocate" starts at 52100 and grows upwards), storm32 60000-60049,
  AVSSUAS 60050-60099. 59800-59809 lies in the unallocated gap 52100-59999, at its far end
  from the allocation cursor; tests/test_vehicle_sim_dialect.py checks it against every
  message id pymavlink ships.

  Frames: positions and velocities of the simulator channel are local NED about the
  scenario origin (x north, y east, z down), yaw clockwise from north, as everywhere on the
  wire. The radar's angles are in the UAV body frame of planner.models (FLU: azimuth
  counter-clockwise from the nose, elevation positive up).
-->
<mavlink>
  <include>common.xml</include>
  <version>2</version>
  <dialect>0</dialect>
  <messages>
    <message id="59800" name="SWARMTRACK_RADAR">
      <description>One radar measurement of the ground target by the sending UAV, taken from the true state (the receiver combines it with its belief of the UAV's pose). Sent at the radar rate only while the target is inside the radar's horizontal field of view and range.</description>
      <field type="uint64_t" name="time_usec" units="us">Measurement time (simulation time since the start of the run).</field>
      <field type="uint8_t" name="sensor_id">Radar instance on this vehicle (0 for the first).</field>
      <field type="float" name="range_m" units="m">Slant range to the target.</field>
      <field type="float" name="azimuth_rad" units="rad">Azimuth in the body frame (x forward, y left, z up), counter-clockwise from the nose, in (-pi, pi].</field>
      <field type="float" name="elevation_rad" units="rad">Elevation above the body x-y plane (negative: target below).</field>
      <field type="float" name="range_var_m2" units="m^2">Variance of range_m.</field>
      <field type="float" name="azimuth_var_rad2" units="rad^2">Variance of azimuth_rad.</field>
      <field type="float" name="elevation_var_rad2" units="rad^2">Variance of elevation_rad.</field>
    </message>
    <message id="59801" name="SWARMTRACK_TARGET_TRUTH">
      <description>True state of the ground target, for evaluation only. Sent on the simulator channel by the simulator (system SIM_SYSTEM_ID, component MAV_COMP_ID_USER1) once per simulation step.</description>
      <field type="uint64_t" name="time_usec" units="us">Simulation time.</field>
      <field type="uint8_t" name="target_id">Target index in the scenario (0 for the first).</field>
      <field type="float" name="x_m" units="m">North position (local NED).</field>
      <field type="float" name="y_m" units="m">East position (local NED).</field>
      <field type="float" name="z_m" units="m">Down position (local NED; 0 on the ground).</field>
      <field type="float" name="vx_mps" units="m/s">North velocity.</field>
      <field type="float" name="vy_mps" units="m/s">East velocity.</field>
      <field type="float" name="yaw_rad" units="rad">Heading, clockwise from north, in (-pi, pi].</field>
      <field type="float" name="speed_mps" units="m/s">Ground speed.</field>
      <field type="float" name="yaw_rate_radps" units="rad/s">Turn rate, clockwise positive.</field>
    </message>
    <message id="59802" name="SWARMTRACK_UAV_TRUTH">
      <description>True state of one UAV (not its navigation estimate), for evaluation only. Sent on the simulator channel by the simulator (system SIM_SYSTEM_ID, component MAV_COMP_ID_USER1) once per simulation step and vehicle.</description>
      <field type="uint64_t" name="time_usec" units="us">Simulation time.</field>
      <field type="uint8_t" name="vehicle_system_id">MAVLink system id of the UAV this state belongs to.</field>
      <field type="float" name="x_m" units="m">North position (local NED).</field>
      <field type="float" name="y_m" units="m">East position (local NED).</field>
      <field type="float" name="z_m" units="m">Down position (local NED).</field>
      <field type="float" name="vx_mps" units="m/s">North velocity.</field>
      <field type="float" name="vy_mps" units="m/s">East velocity.</field>
      <field type="float" name="vz_mps" units="m/s">Down velocity.</field>
      <field type="float" name="pitch_rad" units="rad">Flight-path pitch, nose up positive.</field>
      <field type="float" name="yaw_rad" units="rad">Heading, clockwise from north.</field>
      <field type="float" name="speed_mps" units="m/s">Airspeed input V applied in the last step (noise included).</field>
      <field type="uint8_t" name="crashed">1 if the UAV has crashed (obstacle or ground) and stopped.</field>
    </message>
    <message id="59803" name="SWARMTRACK_SIM_STEP">
      <description>End of simulation step `step`: every telemetry, radar and truth message for time_usec has been sent before this on the same link. Sent by each vehicle on its API link (from the vehicle's system id, component MAV_COMP_ID_USER1) and by the simulator on the simulator channel. In lockstep the world then waits for SWARMTRACK_SIM_STEP_ACK (see vehicle_sim.world).</description>
      <field type="uint64_t" name="time_usec" units="us">Simulation time of the state just published.</field>
      <field type="uint32_t" name="step">Step index k (0 for the initial state); time_usec = k * dt_usec.</field>
      <field type="uint32_t" name="dt_usec" units="us">Length of one step.</field>
      <field type="uint8_t" name="lockstep">1 if the world waits for an acknowledgement before advancing, 0 in real time.</field>
    </message>
    <message id="59804" name="SWARMTRACK_SIM_STEP_ACK">
      <description>Sent by the ground station after it has sent all its setpoints and commands for step `step`. The world applies everything it received before this acknowledgement, then advances one step.</description>
      <field type="uint32_t" name="step">The step being acknowledged.</field>
      <field type="uint8_t" name="target_system">System id of the vehicle the acknowledgement is for; 0 for every vehicle of the world that receives it.</field>
    </message>
  </messages>
</mavlink>
