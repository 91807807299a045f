<?xml version="1.0"?>
<!--
  uavform's holding-mode autopilot, inner loops (sim/jsbsim/autopilot.py,
  HoldAutopilotLaw.inner), evaluated by JSBSim at every FDM step.  The outer loops run in
  Python once per control period and write the demands below (and fcs/throttle-cmd-norm);
  the gains are written once, after the trim.  The channels run only while
  uavform/engaged is 1 (never during the trim, which flies the surfaces itself).

  Each integrator is a pid with its trigger: held (trigger 1) while its output saturates
  in the direction of the error or it sits at its own bound (conditional integration).
-->
<system name="uavform autopilot">
  <property value="0">uavform/engaged</property>
  <property value="0">uavform/bank-demand-rad</property>
  <property value="0">uavform/pitch-demand-rad</property>
  <property value="0">uavform/turn-rate-demand-rad_sec</property>
  <property value="0">uavform/elevator-trim-norm</property>
  <property value="0.436">uavform/gain/bank-slew-rad_sec</property>
  <property value="0">uavform/gain/bank-p</property>
  <property value="0">uavform/gain/bank-i</property>
  <property value="0">uavform/gain/roll-rate-d</property>
  <property value="0">uavform/gain/pitch-p</property>
  <property value="0">uavform/gain/pitch-i</property>
  <property value="0">uavform/gain/pitch-rate-d</property>
  <property value="0">uavform/gain/sideslip-p</property>
  <property value="0">uavform/gain/sideslip-i</property>
  <property value="0">uavform/gain/yaw-damper</property>

  <channel name="uavform pitch" execute="uavform/engaged">
    <summer name="uavform/pitch/error-rad">
      <input>uavform/pitch-demand-rad</input>
      <input>-attitude/theta-rad</input>
    </summer>
    <pure_gain name="uavform/pitch/p-term">
      <input>uavform/pitch/error-rad</input>
      <gain>uavform/gain/pitch-p</gain>
    </pure_gain>
    <pure_gain name="uavform/pitch/d-term">
      <input>velocities/q-rad_sec</input>
      <gain>uavform/gain/pitch-rate-d</gain>
    </pure_gain>
    <!-- elevator -1 = nose up: trim - (P e - D q + I) -->
    <summer name="uavform/pitch/elevator-raw">
      <input>uavform/elevator-trim-norm</input>
      <input>-uavform/pitch/p-term</input>
      <input>uavform/pitch/d-term</input>
      <input>-uavform/pitch/integrator</input>
    </summer>
    <switch name="uavform/pitch/hold">
      <default value="0"/>
      <test logic="OR" value="1">
        uavform/pitch/elevator-raw gt 1
        uavform/pitch/elevator-raw lt -1
        <test logic="AND">
          uavform/pitch/integrator ge 0.5
          uavform/pitch/error-rad gt 0
        </test>
        <test logic="AND">
          uavform/pitch/integrator le -0.5
          uavform/pitch/error-rad lt 0
        </test>
      </test>
    </switch>
    <pid name="uavform/pitch/integrator">
      <input>uavform/pitch/error-rad</input>
      <ki type="rect">uavform/gain/pitch-i</ki>
      <trigger>uavform/pitch/hold</trigger>
    </pid>
    <pure_gain name="uavform/pitch/elevator">
      <input>uavform/pitch/elevator-raw</input>
      <gain>1</gain>
      <clipto>
        <min>-1</min>
        <max>1</max>
      </clipto>
      <output>fcs/elevator-cmd-norm</output>
    </pure_gain>
  </channel>

  <channel name="uavform roll" execute="uavform/engaged">
    <actuator name="uavform/roll/bank-cmd-rad">
      <input>uavform/bank-demand-rad</input>
      <rate_limit>uavform/gain/bank-slew-rad_sec</rate_limit>
    </actuator>
    <summer name="uavform/roll/error-rad">
      <input>uavform/roll/bank-cmd-rad</input>
      <input>-attitude/phi-rad</input>
    </summer>
    <pure_gain name="uavform/roll/p-term">
      <input>uavform/roll/error-rad</input>
      <gain>uavform/gain/bank-p</gain>
    </pure_gain>
    <pure_gain name="uavform/roll/d-term">
      <input>velocities/p-rad_sec</input>
      <gain>uavform/gain/roll-rate-d</gain>
    </pure_gain>
    <summer name="uavform/roll/aileron-raw">
      <input>uavform/roll/p-term</input>
      <input>uavform/roll/integrator</input>
      <input>-uavform/roll/d-term</input>
    </summer>
    <!-- the bank integrator trims small errors only (|e| < 0.1 rad) -->
    <switch name="uavform/roll/hold">
      <default value="0"/>
      <test logic="OR" value="1">
        uavform/roll/error-rad ge 0.1
        uavform/roll/error-rad le -0.1
        <test logic="AND">
          uavform/roll/aileron-raw gt 1
          uavform/roll/error-rad gt 0
        </test>
        <test logic="AND">
          uavform/roll/aileron-raw lt -1
          uavform/roll/error-rad le 0
        </test>
        <test logic="AND">
          uavform/roll/integrator ge 0.3
          uavform/roll/error-rad gt 0
        </test>
        <test logic="AND">
          uavform/roll/integrator le -0.3
          uavform/roll/error-rad lt 0
        </test>
      </test>
    </switch>
    <pid name="uavform/roll/integrator">
      <input>uavform/roll/error-rad</input>
      <ki type="rect">uavform/gain/bank-i</ki>
      <trigger>uavform/roll/hold</trigger>
    </pid>
    <pure_gain name="uavform/roll/aileron">
      <input>uavform/roll/aileron-raw</input>
      <gain>1</gain>
      <clipto>
        <min>-1</min>
        <max>1</max>
      </clipto>
      <output>fcs/aileron-cmd-norm</output>
    </pure_gain>
  </channel>

  <channel name="uavform yaw" execute="uavform/engaged">
    <!-- yaw-rate reference of the coordinated turn: omega_c cos(phi) -->
    <fcs_function name="uavform/yaw/rate-error-rad_sec">
      <function>
        <difference>
          <property>velocities/r-rad_sec</property>
          <product>
            <property>uavform/turn-rate-demand-rad_sec</property>
            <cos><property>attitude/phi-rad</property></cos>
          </product>
        </difference>
      </function>
    </fcs_function>
    <pure_gain name="uavform/yaw/damper">
      <input>uavform/yaw/rate-error-rad_sec</input>
      <gain>uavform/gain/yaw-damper</gain>
    </pure_gain>
    <pure_gain name="uavform/yaw/p-term">
      <input>aero/beta-rad</input>
      <gain>uavform/gain/sideslip-p</gain>
    </pure_gain>
    <!-- beta > 0: nose left of the airflow, rudder -: yaw right -->
    <summer name="uavform/yaw/rudder-raw">
      <input>uavform/yaw/damper</input>
      <input>-uavform/yaw/p-term</input>
      <input>-uavform/yaw/integrator</input>
    </summer>
    <switch name="uavform/yaw/hold">
      <default value="0"/>
      <test logic="OR" value="1">
        uavform/yaw/rudder-raw gt 1
        uavform/yaw/rudder-raw lt -1
        <test logic="AND">
          uavform/yaw/integrator ge 0.5
          aero/beta-rad gt 0
        </test>
        <test logic="AND">
          uavform/yaw/integrator le -0.5
          aero/beta-rad lt 0
        </test>
      </test>
    </switch>
    <pid name="uavform/yaw/integrator">
      <input>aero/beta-rad</input>
      <ki type="rect">uavform/gain/sideslip-i</ki>
      <trigger>uavform/yaw/hold</trigger>
    </pid>
    <pure_gain name="uavform/yaw/rudder">
      <input>uavform/yaw/rudder-raw</input>
      <gain>1</gain>
      <clipto>
        <min>-1</min>
        <max>1</max>
      </clipto>
      <output>fcs/rudder-cmd-norm</output>
    </pure_gain>
  </channel>
</system>
