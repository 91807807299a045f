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
    <!-- elevator -1 = nose up: trim - (P e - D q + I), the sum of a summer in its order:
         0 + trim + (-P e) + D q + (-I) + 0 (its bias) -->
    <fcs_function name="uavform/pitch/elevator-raw">
      <function>
        <sum>
          <property>uavform/elevator-trim-norm</property>
          <product>
            <value>-1</value>
            <property>uavform/gain/pitch-p</property>
            <property>uavform/pitch/error-rad</property>
          </product>
          <product>
            <property>uavform/gain/pitch-rate-d</property>
            <property>velocities/q-rad_sec</property>
          </product>
          <product>
            <value>-1</value>
            <property>uavform/pitch/integrator</property>
          </product>
          <value>0</value>
        </sum>
      </function>
    </fcs_function>
    <!-- the integrator held (1) while the elevator saturates or it sits at its bound with the error pushing on -->
    <fcs_function name="uavform/pitch/hold">
      <function>
        <or>
          <gt><property>uavform/pitch/elevator-raw</property><value>1</value></gt>
          <lt><property>uavform/pitch/elevator-raw</property><value>-1</value></lt>
          <and><ge><property>uavform/pitch/integrator</property><value>0.5</value></ge><gt><property>uavform/pitch/error-rad</property><value>0</value></gt></and>
          <and><le><property>uavform/pitch/integrator</property><value>-0.5</value></le><lt><property>uavform/pitch/error-rad</property><value>0</value></lt></and>
        </or>
      </function>
    </fcs_function>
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
    <!-- P e + I - D p, as a summer sums it: 0 + P e + I + (-D p) + 0 -->
    <fcs_function name="uavform/roll/aileron-raw">
      <function>
        <sum>
          <product>
            <property>uavform/gain/bank-p</property>
            <property>uavform/roll/error-rad</property>
          </product>
          <property>uavform/roll/integrator</property>
          <product>
            <value>-1</value>
            <property>uavform/gain/roll-rate-d</property>
            <property>velocities/p-rad_sec</property>
          </product>
          <value>0</value>
        </sum>
      </function>
    </fcs_function>
    <!-- the bank integrator trims small errors only (|e| < 0.1 rad); held at saturation and at its bound -->
    <fcs_function name="uavform/roll/hold">
      <function>
        <or>
          <ge><property>uavform/roll/error-rad</property><value>0.1</value></ge>
          <le><property>uavform/roll/error-rad</property><value>-0.1</value></le>
          <and><gt><property>uavform/roll/aileron-raw</property><value>1</value></gt><gt><property>uavform/roll/error-rad</property><value>0</value></gt></and>
          <and><lt><property>uavform/roll/aileron-raw</property><value>-1</value></lt><le><property>uavform/roll/error-rad</property><value>0</value></le></and>
          <and><ge><property>uavform/roll/integrator</property><value>0.3</value></ge><gt><property>uavform/roll/error-rad</property><value>0</value></gt></and>
          <and><le><property>uavform/roll/integrator</property><value>-0.3</value></le><lt><property>uavform/roll/error-rad</property><value>0</value></lt></and>
        </or>
      </function>
    </fcs_function>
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
    <!-- beta > 0: nose left of the airflow, rudder -: yaw right.  The yaw damper on the
         error to the coordinated turn's yaw rate omega_c cos(phi), less the sideslip's P and
         I, as a summer sums them: 0 + K_r (r - omega_c cos phi) + (-K_b beta) + (-I) + 0 -->
    <fcs_function name="uavform/yaw/rudder-raw">
      <function>
        <sum>
          <product>
            <property>uavform/gain/yaw-damper</property>
            <difference>
              <property>velocities/r-rad_sec</property>
              <product>
                <property>uavform/turn-rate-demand-rad_sec</property>
                <cos><property>attitude/phi-rad</property></cos>
              </product>
            </difference>
          </product>
          <product>
            <value>-1</value>
            <property>uavform/gain/sideslip-p</property>
            <property>aero/beta-rad</property>
          </product>
          <product>
            <value>-1</value>
            <property>uavform/yaw/integrator</property>
          </product>
          <value>0</value>
        </sum>
      </function>
    </fcs_function>
    <!-- held while the rudder saturates or the integrator sits at its bound -->
    <fcs_function name="uavform/yaw/hold">
      <function>
        <or>
          <gt><property>uavform/yaw/rudder-raw</property><value>1</value></gt>
          <lt><property>uavform/yaw/rudder-raw</property><value>-1</value></lt>
          <and><ge><property>uavform/yaw/integrator</property><value>0.5</value></ge><gt><property>aero/beta-rad</property><value>0</value></gt></and>
          <and><le><property>uavform/yaw/integrator</property><value>-0.5</value></le><lt><property>aero/beta-rad</property><value>0</value></lt></and>
        </or>
      </function>
    </fcs_function>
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
