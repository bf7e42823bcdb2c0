<?xml version="1.0"?>
<mavlink>
  <!-- uavbrake: anti-skid brake controller on the companion computer.                     -->
  <!-- Message ids 42650-42659: free in common.xml and in every dialect pymavlink 2.4.50   -->
  <!-- ships (icarous uses 42000-42099, cubepilot 50001-50005, csAirLink 52000-52001).      -->
  <!-- Regenerate protocols/generated/uavbrake.py with: python -m protocols.regenerate      -->
  <include>common.xml</include>
  <version>1</version>
  <dialect>0</dialect>
  <enums>
    <enum name="UAVBRAKE_MODE">
      <description>Mode of the aircraft's or one wheel's brake state machine.</description>
      <entry value="0" name="UAVBRAKE_MODE_STANDBY">
        <description>In the air: no clamp force.</description>
      </entry>
      <entry value="1" name="UAVBRAKE_MODE_ARMED">
        <description>On the ground, wheels spun up, waiting for a brake demand.</description>
      </entry>
      <entry value="2" name="UAVBRAKE_MODE_BRAKING">
        <description>Anti-skid slip control active.</description>
      </entry>
      <entry value="3" name="UAVBRAKE_MODE_LOW_SPEED">
        <description>Below the slip cut-off speed: non-skid force mode down to a stop.</description>
      </entry>
      <entry value="4" name="UAVBRAKE_MODE_FAULT">
        <description>Degraded: brake released or in the safe fallback, see faults.</description>
      </entry>
    </enum>
    <enum name="UAVBRAKE_FAULT" bitmask="true">
      <description>Aircraft-level fault flags of BRAKE_STATUS.</description>
      <entry value="1" name="UAVBRAKE_FAULT_GROUND_SPEED_STALE"/>
      <entry value="2" name="UAVBRAKE_FAULT_WHEEL_SPEED_STALE"/>
      <entry value="4" name="UAVBRAKE_FAULT_EMA_STATUS_STALE"/>
      <entry value="8" name="UAVBRAKE_FAULT_EMA_FAULT"/>
      <entry value="16" name="UAVBRAKE_FAULT_CAN_REJECTS"/>
      <entry value="32" name="UAVBRAKE_FAULT_BRAKE_COMMAND_STALE"/>
      <entry value="64" name="UAVBRAKE_FAULT_IMPLAUSIBLE_INPUT"/>
      <entry value="128" name="UAVBRAKE_FAULT_LOG_DEGRADED"/>
      <entry value="256" name="UAVBRAKE_FAULT_DEADLINE_MISS"/>
      <entry value="512" name="UAVBRAKE_FAULT_CAN_BUS_ERROR"/>
      <entry value="1024" name="UAVBRAKE_FAULT_MAVLINK_SIGNING_MISMATCH">
        <description>For at least 1 s every message on one of the brake controller's links failed signing (unsigned, or a bad signature), and no correctly signed one arrived since. On the autopilot link the brake controller refuses to arm while this holds (STANDBY, brakes released); on a ground-station link it is reported only.</description>
      </entry>
    </enum>
    <enum name="UAVBRAKE_ARM">
      <description>BRAKE_COMMAND arm field.</description>
      <entry value="0" name="UAVBRAKE_ARM_DISARM">
        <description>Release and ignore the demand.</description>
      </entry>
      <entry value="1" name="UAVBRAKE_ARM_ARM">
        <description>Apply the demand once the protections allow.</description>
      </entry>
    </enum>
    <enum name="UAVBRAKE_BRAKE_MODE">
      <description>The aircraft's brake mode, chosen by BRAKE_COMMAND; the anti-skid works under every one, with priority over it.</description>
      <entry value="0" name="UAVBRAKE_BRAKE_MODE_MAX">
        <description>Brake at the friction limit (the anti-skid's optimum). A sender without the brake_mode field sends this.</description>
      </entry>
      <entry value="1" name="UAVBRAKE_BRAKE_MODE_MANUAL">
        <description>The demand (0..1) sets the clamp force, from 0 to the configured maximum; the anti-skid only lowers it.</description>
      </entry>
      <entry value="2" name="UAVBRAKE_BRAKE_MODE_DECEL">
        <description>Autobrake: hold the deceleration in target (m/s^2).</description>
      </entry>
      <entry value="3" name="UAVBRAKE_BRAKE_MODE_DECEL_LOW">
        <description>Autobrake at the LOW preset (parameter BRK_DECEL_LOW, 1.7 m/s^2 by default).</description>
      </entry>
      <entry value="4" name="UAVBRAKE_BRAKE_MODE_DECEL_MEDIUM">
        <description>Autobrake at the MEDIUM preset (BRK_DECEL_MED, 3.0 m/s^2 by default).</description>
      </entry>
      <entry value="5" name="UAVBRAKE_BRAKE_MODE_DECEL_HIGH">
        <description>Autobrake at the HIGH preset (BRK_DECEL_HIGH, 4.5 m/s^2 by default).</description>
      </entry>
      <entry value="6" name="UAVBRAKE_BRAKE_MODE_RTO">
        <description>Rejected take-off: arms on the ground below BRK_RTO_ARM_SPD with no demand, disarms off the ground or above BRK_RTO_LIFTOFF. A reject (a demand, or the THROTTLE_IDLE flag) at or above BRK_RTO_MIN_SPD brakes at MAX to the stop; otherwise the demand sets the clamp force, as MANUAL.</description>
      </entry>
      <entry value="7" name="UAVBRAKE_BRAKE_MODE_STOP_AT">
        <description>Stop at the runway position in target (m past the runway threshold, 0..10000): the brake controller tracks the deceleration that stops the aircraft there, from its GNSS position along the runway (the threshold and the runway heading are parameters BRK_THR_LAT, BRK_THR_LON, BRK_RWY_HDG); refused, with a STATUSTEXT, while no threshold is configured (both 0).</description>
      </entry>
    </enum>
    <enum name="UAVBRAKE_ROLE">
      <description>BRAKE_STATUS role: which service process is in command.</description>
      <entry value="0" name="UAVBRAKE_ROLE_SOLE">
        <description>No warm standby is configured.</description>
      </entry>
      <entry value="1" name="UAVBRAKE_ROLE_PRIMARY">
        <description>The primary, in command since its start; a standby may be waiting.</description>
      </entry>
      <entry value="2" name="UAVBRAKE_ROLE_TOOK_OVER">
        <description>The standby, in command since the primary's process was gone.</description>
      </entry>
    </enum>
    <enum name="UAVBRAKE_COMMAND_FLAGS" bitmask="true">
      <description>BRAKE_COMMAND flags.</description>
      <entry value="1" name="UAVBRAKE_COMMAND_FLAGS_THROTTLE_IDLE">
        <description>The throttle is at idle: in RTO, a reject (demand 1).</description>
      </entry>
    </enum>
    <enum name="UAVBRAKE_BRAKE_FLAGS" bitmask="true">
      <description>BRAKE_STATUS brake_flags.</description>
      <entry value="1" name="UAVBRAKE_BRAKE_FLAGS_LIMITED">
        <description>The anti-skid holds every braking wheel below what the brake mode asks: the runway cannot give the target (for at least 0.5 s).</description>
      </entry>
      <entry value="2" name="UAVBRAKE_BRAKE_FLAGS_RTO_ARMED">
        <description>RTO is armed.</description>
      </entry>
      <entry value="4" name="UAVBRAKE_BRAKE_FLAGS_RTO_TRIGGERED">
        <description>A reject triggered RTO: maximum braking to the stop.</description>
      </entry>
      <entry value="8" name="UAVBRAKE_BRAKE_FLAGS_STOP_OVERRUN">
        <description>STOP_AT: the runway's friction (the controller's estimate, else the planning friction) stops the aircraft beyond the point; it brakes at the limit.</description>
      </entry>
      <entry value="16" name="UAVBRAKE_BRAKE_FLAGS_POSITION_LOST">
        <description>STOP_AT: no GNSS position for BRK_POS_TIMEOUT; braking at the last target deceleration.</description>
      </entry>
    </enum>
    <enum name="COMP_METADATA_TYPE">
      <description>Types of component metadata (as in MAVLink's development.xml, https://mavlink.io/en/messages/development.html#COMP_METADATA_TYPE; pymavlink 2.4.50's common.xml lacks it).</description>
      <entry value="0" name="COMP_METADATA_TYPE_GENERAL">
        <description>General information about the component; names the other metadata files. Served over MAVLink FTP.</description>
      </entry>
      <entry value="1" name="COMP_METADATA_TYPE_PARAMETER">
        <description>Parameter metadata.</description>
      </entry>
    </enum>
  </enums>
  <messages>
    <message id="42650" name="BRAKE_STATUS">
      <description>Brake controller telemetry to the ground station, per braked wheel (up to 4; entries beyond wheel_count are 0).</description>
      <field type="uint64_t" name="time_usec" units="us">Time since the service started.</field>
      <field type="float" name="reference_speed" units="m/s">Aircraft reference ground speed estimate.</field>
      <field type="float[4]" name="slip">Longitudinal slip per wheel, 0 free rolling, 1 locked.</field>
      <field type="float[4]" name="slip_reference">Slip reference per wheel.</field>
      <field type="float[4]" name="current" units="A">Measured EMA motor current per wheel.</field>
      <field type="float[4]" name="clamp_force" units="N">Measured clamp force per wheel.</field>
      <field type="float[4]" name="peak_friction">Estimated peak tyre-runway friction coefficient per wheel.</field>
      <field type="float[4]" name="optimal_slip">Estimated slip at peak friction per wheel.</field>
      <field type="uint32_t" name="faults" enum="UAVBRAKE_FAULT" display="bitmask">Aircraft-level fault flags.</field>
      <field type="uint8_t" name="mode" enum="UAVBRAKE_MODE">Aircraft brake state (the most severe of the wheels' states; the chosen brake mode is brake_mode).</field>
      <field type="uint8_t[4]" name="wheel_mode" enum="UAVBRAKE_MODE">Mode per wheel.</field>
      <field type="uint8_t[4]" name="wheel_faults">EMA fault bits per wheel (EMA_HEARTBEAT FaultWord, low byte).</field>
      <field type="uint8_t" name="wheel_count">Number of valid wheel entries, 0..4.</field>
      <extensions/>
      <field type="int64_t" name="clock_offset" units="us">The autopilot's clock minus the brake controller's monotonic clock, measured by TIMESYNC; 0 while timesync_rtt is 0.</field>
      <field type="uint32_t" name="timesync_rtt" units="us">Round trip of the TIMESYNC exchange the offset comes from; 0: no answer yet, and the sample ages are the configured worst case.</field>
      <field type="float" name="sample_age_max" units="s">Largest age, since its measurement on the autopilot, of the timestamped samples (WHEEL_DISTANCE, GLOBAL_POSITION_INT, the IMU) the last loop read; NaN: none read yet.</field>
      <field type="uint8_t" name="brake_mode" enum="UAVBRAKE_BRAKE_MODE">The brake mode in force (the last valid BRAKE_COMMAND's).</field>
      <field type="float" name="brake_target">The mode's target: a deceleration in m/s^2 (DECEL and its presets), the demand 0..1 (MANUAL, RTO), the stop point in m past the threshold (STOP_AT); NaN for MAX.</field>
      <field type="float" name="deceleration" units="m/s/s">Achieved deceleration, from the reference speed as the brake controller sees it, low-passed; NaN before braking.</field>
      <field type="uint8_t" name="brake_flags" enum="UAVBRAKE_BRAKE_FLAGS" display="bitmask">Brake-mode flags.</field>
      <field type="uint8_t" name="role" enum="UAVBRAKE_ROLE">The sending process's role: with a warm standby, whether it is the primary it started as or the standby that took over.</field>
      <field type="float" name="stop_position" units="m">Where the aircraft stops at the deceleration achieved, m past the runway threshold; NaN without a position or while not braking.</field>
    </message>
    <message id="42651" name="BRAKE_COMMAND">
      <description>Brake demand from the autopilot or the pilot, streamed at 10 Hz or more; the brake controller releases when it stops arriving.</description>
      <field type="uint8_t" name="target_system">System ID.</field>
      <field type="uint8_t" name="target_component">Component ID of the brake controller.</field>
      <field type="uint32_t" name="time_boot_ms" units="ms">Sender's time since boot.</field>
      <field type="float" name="demand">Brake demand, 0 none .. 1 maximum.</field>
      <field type="uint8_t" name="arm" enum="UAVBRAKE_ARM">Arm or disarm the brake controller.</field>
      <extensions/>
      <field type="uint8_t" name="brake_mode" enum="UAVBRAKE_BRAKE_MODE">Brake mode; 0 (MAX) from a sender without the field. Braking still needs a demand above 0.05.</field>
      <field type="float" name="target">DECEL: the target deceleration, m/s^2, in (0, 20]; STOP_AT: the stop point, m past the runway threshold, 0..10000; ignored otherwise.</field>
      <field type="uint8_t" name="flags" enum="UAVBRAKE_COMMAND_FLAGS" display="bitmask">Command flags.</field>
    </message>
    <message id="397" name="COMPONENT_METADATA">
      <description>The MAVLink FTP URI and CRC32 of the component's general metadata file; requested with MAV_CMD_REQUEST_MESSAGE (param1 397). The definition of MAVLink's development.xml (https://mavlink.io/en/messages/development.html#COMPONENT_METADATA), which pymavlink 2.4.50's common.xml lacks; the same fields give the same CRC_EXTRA (182).</description>
      <field type="uint32_t" name="time_boot_ms" units="ms">Timestamp (time since system boot).</field>
      <field type="uint32_t" name="file_crc">CRC32 of the general metadata file.</field>
      <field type="char[100]" name="uri">MAVLink FTP URI for the general metadata file (COMP_METADATA_TYPE_GENERAL). The string needs to be zero terminated.</field>
    </message>
  </messages>
</mavlink>
