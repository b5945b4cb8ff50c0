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
    <!-- Two messages of upstream MAVLink's common.xml that pymavlink 2.4.50's copy lacks,
         defined field for field as upstream (so their CRC extras, 217 and 182, are
         upstream's): PROTOCOL_VERSION for the MAVLink 2 handshake, COMPONENT_METADATA for
         the component-information service. -->
    <message id="300" name="PROTOCOL_VERSION">
      <description>Version and capability of protocol version. This message can be requested with MAV_CMD_REQUEST_MESSAGE and is used as part of the handshaking to establish which MAVLink version should be used on the network.</description>
      <field type="uint16_t" name="version">Currently active MAVLink version number * 100: v1.0 is 100, v2.0 is 200, etc.</field>
      <field type="uint16_t" name="min_version">Minimum MAVLink version supported</field>
      <field type="uint16_t" name="max_version">Maximum MAVLink version supported (set to the same value as version by default)</field>
      <field type="uint8_t[8]" name="spec_version_hash">The first 8 bytes (not characters printed in hex!) of the git hash.</field>
      <field type="uint8_t[8]" name="library_version_hash">The first 8 bytes (not characters printed in hex!) of the git hash.</field>
    </message>
    <message id="397" name="COMPONENT_METADATA">
      <description>Component metadata message, which may be requested using MAV_CMD_REQUEST_MESSAGE. The general metadata file it points to (served over MAVLink FTP, uri scheme mftp://) names the other metadata files of the component.</description>
      <field type="uint32_t" name="time_boot_ms" units="ms">Timestamp (time since system boot).</field>
      <field type="uint32_t" name="file_crc">CRC32 of the general metadata file.</field>
      <field type="char[100]" name="uri">MAVLink FTP URI for the general metadata file (COMP_METADATA_TYPE_GENERAL), which may be compressed with xz. The file contains general component metadata, and may contain URI links for additional metadata (see COMP_METADATA_TYPE). The information is static from boot, and may be generated at compile time. The string needs to be zero terminated.</field>
    </message>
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
