<?xml version="1.0"?>
<!--
  wavehil MAVLink 2 dialect: wave-variable samples and the status/control
  messages of the wavehil emulator that common.xml has no message for.

  Message ids 25000..25099 are reserved for this dialect (a block no
  registered dialect in pymavlink's all.xml uses; tests/test_mavlink.py checks
  it). Standard traffic (HEARTBEAT, ATTITUDE, LOCAL_POSITION_NED,
  SET_POSITION_TARGET_LOCAL_NED, STATUSTEXT, ...) uses common.xml.

  After editing this file run `python tools/gen_dialect.py` and commit the
  regenerated shared/mavlink/wavehil_v20.py (the tests compare the two).
-->
<mavlink>
  <include>common.xml</include>
  <version>1</version>
  <dialect>250</dialect>
  <enums>
    <enum name="WAVEHIL_DIRECTION">
      <description>Direction of a wave-sample stream.</description>
      <entry value="0" name="WAVEHIL_DIRECTION_UP">
        <description>Vehicle to ground station (samples of the sampler output u_s).</description>
      </entry>
      <entry value="1" name="WAVEHIL_DIRECTION_DOWN">
        <description>Ground station to vehicle (samples of the controller wave v_c).</description>
      </entry>
      <entry value="2" name="WAVEHIL_DIRECTION_BOTH">
        <description>Both directions (only meaningful in WAVEHIL_LINK_CONFIG).</description>
      </entry>
    </enum>
    <enum name="WAVEHIL_LINK_CONFIG_FLAG" bitmask="true">
      <description>Which fields of a WAVEHIL_LINK_CONFIG message are set. Fields whose bit is clear are ignored and the shim keeps its current value, so a message can change a single parameter.</description>
      <entry value="1" name="WAVEHIL_LINK_CONFIG_FLAG_DELAY">
        <description>delay_ms is set.</description>
      </entry>
      <entry value="2" name="WAVEHIL_LINK_CONFIG_FLAG_JITTER">
        <description>jitter_ms is set.</description>
      </entry>
      <entry value="4" name="WAVEHIL_LINK_CONFIG_FLAG_LOSS">
        <description>loss is set; this selects the Bernoulli (correlated) loss model and removes any Gilbert-Elliott model.</description>
      </entry>
      <entry value="8" name="WAVEHIL_LINK_CONFIG_FLAG_LOSS_CORR">
        <description>loss_corr is set.</description>
      </entry>
      <entry value="16" name="WAVEHIL_LINK_CONFIG_FLAG_DUPLICATE">
        <description>duplicate is set.</description>
      </entry>
      <entry value="32" name="WAVEHIL_LINK_CONFIG_FLAG_CORRUPT">
        <description>corrupt is set.</description>
      </entry>
      <entry value="64" name="WAVEHIL_LINK_CONFIG_FLAG_RATE">
        <description>rate_kbps is set (0 = no rate limit).</description>
      </entry>
      <entry value="128" name="WAVEHIL_LINK_CONFIG_FLAG_GE">
        <description>ge_p, ge_r, ge_loss_bad and ge_loss_good are set (as one group); this selects the Gilbert-Elliott loss model. With ge_p = ge_r = ge_loss_bad = ge_loss_good = 0 the Gilbert-Elliott model is removed (no loss from it).</description>
      </entry>
      <entry value="256" name="WAVEHIL_LINK_CONFIG_FLAG_JITTER_DIST">
        <description>jitter_dist is set.</description>
      </entry>
      <entry value="512" name="WAVEHIL_LINK_CONFIG_FLAG_REORDER">
        <description>reorder is set.</description>
      </entry>
      <entry value="1024" name="WAVEHIL_LINK_CONFIG_FLAG_BLACKOUT">
        <description>blackout_s is set: start a blackout now that lasts blackout_s seconds.</description>
      </entry>
      <entry value="2048" name="WAVEHIL_LINK_CONFIG_FLAG_JITTER_CORR">
        <description>jitter_corr is set.</description>
      </entry>
      <entry value="4096" name="WAVEHIL_LINK_CONFIG_FLAG_QUEUE_LIMIT">
        <description>queue_limit is set.</description>
      </entry>
    </enum>
    <enum name="WAVEHIL_JITTER_DIST">
      <description>Shape of the delay jitter (netem's distribution tables).</description>
      <entry value="0" name="WAVEHIL_JITTER_DIST_UNIFORM">
        <description>Uniform on delay_ms +- jitter_ms.</description>
      </entry>
      <entry value="1" name="WAVEHIL_JITTER_DIST_NORMAL">
        <description>Normal, standard deviation jitter_ms.</description>
      </entry>
      <entry value="2" name="WAVEHIL_JITTER_DIST_PARETO">
        <description>Pareto (netem shape), standardised to standard deviation jitter_ms.</description>
      </entry>
      <entry value="3" name="WAVEHIL_JITTER_DIST_PARETONORMAL">
        <description>netem's 0.25 normal + 0.75 Pareto mix, standardised to standard deviation jitter_ms.</description>
      </entry>
    </enum>
    <enum name="WAVEHIL_CONTROLLER">
      <description>Which loop closes the network.</description>
      <entry value="0" name="WAVEHIL_CONTROLLER_PASSIVE">
        <description>Wave variables with the strictly output passive compensator.</description>
      </entry>
      <entry value="1" name="WAVEHIL_CONTROLLER_NAIVE">
        <description>Non-passive baseline: sampled outputs up, held inputs down.</description>
      </entry>
    </enum>
    <enum name="WAVEHIL_RECEIVER">
      <description>Receiver policy for late, lost, duplicated or reordered wave samples.</description>
      <entry value="0" name="WAVEHIL_RECEIVER_ZERO">
        <description>Newest unused sample, else 0; stale and duplicate samples discarded.</description>
      </entry>
      <entry value="1" name="WAVEHIL_RECEIVER_BUDGET">
        <description>Hold the newest value, scaled so the emitted energy never exceeds the newest known sent energy.</description>
      </entry>
      <entry value="2" name="WAVEHIL_RECEIVER_PLAYOUT">
        <description>Use sample j-D if it has arrived, else fall back.</description>
      </entry>
      <entry value="3" name="WAVEHIL_RECEIVER_HOLD_LAST">
        <description>Hold the last sample without an energy budget. Not passive.</description>
      </entry>
    </enum>
    <enum name="WAVEHIL_MODEL">
      <description>Design model of the vehicle's backstepping controller.</description>
      <entry value="0" name="WAVEHIL_MODEL_EXACT">
        <description>Neglected terms moved into f: design model equals the plant.</description>
      </entry>
      <entry value="1" name="WAVEHIL_MODEL_PAPER">
        <description>The printed small-angle forms.</description>
      </entry>
    </enum>
    <enum name="WAVEHIL_VERDICT">
      <description>Health verdict of a running loop.</description>
      <entry value="0" name="WAVEHIL_VERDICT_OK">
        <description>Bounded and tracking.</description>
      </entry>
      <entry value="1" name="WAVEHIL_VERDICT_BOUNDED">
        <description>Bounded but not tracking.</description>
      </entry>
      <entry value="2" name="WAVEHIL_VERDICT_NAN">
        <description>State became NaN or infinite.</description>
      </entry>
      <entry value="3" name="WAVEHIL_VERDICT_SINGULAR">
        <description>A backstepping input matrix lost full row rank.</description>
      </entry>
      <entry value="4" name="WAVEHIL_VERDICT_FLY_AWAY">
        <description>Too far from the setpoint.</description>
      </entry>
      <entry value="5" name="WAVEHIL_VERDICT_DIVERGING">
        <description>Tracking error growing.</description>
      </entry>
      <entry value="6" name="WAVEHIL_VERDICT_TILT">
        <description>Attitude beyond the tilt limit.</description>
      </entry>
    </enum>
    <enum name="WAVEHIL_FAILSAFE">
      <description>Link-loss failsafe state of the vehicle.</description>
      <entry value="0" name="WAVEHIL_FAILSAFE_NONE">
        <description>Link up: the passive wave loop is in control.</description>
      </entry>
      <entry value="1" name="WAVEHIL_FAILSAFE_HOLD">
        <description>Ground station lost: holding the position where the link was lost.</description>
      </entry>
      <entry value="2" name="WAVEHIL_FAILSAFE_RTL">
        <description>Ground station lost: returning home at the current altitude, then landing.</description>
      </entry>
      <entry value="3" name="WAVEHIL_FAILSAFE_LAND">
        <description>Ground station lost: landing where it is.</description>
      </entry>
    </enum>
  </enums>
  <messages>
    <message id="25000" name="WAVEHIL_WAVE_SAMPLE">
      <description>One wave sample of one direction. Values and energy are doubles so the receiver's energy ledger sees exactly the sender's numbers (no float32 rounding). Wave samples are in generalised sqrt(energy) units, energies in the matching energy units.</description>
      <field type="uint64_t" name="time_usec" units="us">Sender clock when the sample was produced (us; an int64 sender time is carried as its two's complement).</field>
      <field type="double" name="energy">Cumulative sent energy E_s(seq) = sum over k &lt;= seq of |w(k)|^2, including this sample. Finite and &gt;= 0.</field>
      <field type="uint32_t" name="seq">Sequence number j of the sample in its direction (index of the sender's network period).</field>
      <field type="uint32_t" name="period_us" units="us">Sender's network period T_N (us), &gt; 0.</field>
      <field type="uint32_t" name="incarnation">Sender incarnation, chosen once per sender process start. A restarted sender has a new one and its energy counts from 0 again; receivers keep the earlier incarnations' energy and discard their late frames.</field>
      <field type="uint8_t" name="vehicle_id">Vehicle the sample belongs to.</field>
      <field type="uint8_t" name="direction" enum="WAVEHIL_DIRECTION">0 = up (vehicle to ground), 1 = down (ground to vehicle).</field>
      <field type="uint8_t" name="channels">Number of used entries of values (1..8); unused entries are 0.</field>
      <field type="double[8]" name="values">Wave values w(j), channels entries used (order N, E, D, yaw for the quadrotor).</field>
    </message>
    <message id="25001" name="WAVEHIL_LINK_CONFIG">
      <description>Live control of the network-impairment shim. Only the fields whose WAVEHIL_LINK_CONFIG_FLAG bit is set in flags are applied; reset is applied first, then the flagged fields.</description>
      <field type="uint8_t" name="vehicle_id">Vehicle whose link is configured.</field>
      <field type="uint8_t" name="direction" enum="WAVEHIL_DIRECTION">Direction to configure: 0 = up, 1 = down, 2 = both.</field>
      <field type="uint16_t" name="flags" enum="WAVEHIL_LINK_CONFIG_FLAG" display="bitmask">Which of the following fields are set.</field>
      <field type="float" name="delay_ms" units="ms">Base one-way delay (ms), &gt;= 0.</field>
      <field type="float" name="jitter_ms" units="ms">Jitter scale (ms), &gt;= 0.</field>
      <field type="float" name="loss">Mean loss probability, 0..1.</field>
      <field type="float" name="loss_corr">Lag-1 correlation of successive losses, 0..1 (exclusive).</field>
      <field type="float" name="duplicate">Duplication probability, 0..1.</field>
      <field type="float" name="corrupt">Probability that one payload bit of a delivered copy is flipped, 0..1.</field>
      <field type="float" name="rate_kbps" units="kbit/s">Serialisation rate (kbit/s, 1 kbit = 1000 bit); 0 = unlimited.</field>
      <field type="float" name="ge_p">Gilbert-Elliott P(good to bad) per packet, 0..1.</field>
      <field type="float" name="ge_r">Gilbert-Elliott P(bad to good) per packet, 0..1.</field>
      <field type="float" name="ge_loss_bad">Gilbert-Elliott loss probability in the bad state (1-h), 0..1.</field>
      <field type="float" name="ge_loss_good">Gilbert-Elliott loss probability in the good state (1-k), 0..1.</field>
      <field type="uint8_t" name="jitter_dist" enum="WAVEHIL_JITTER_DIST">Jitter distribution.</field>
      <field type="uint8_t" name="reorder">1 = jittered packets may overtake each other, 0 = FIFO.</field>
      <field type="float" name="blackout_s" units="s">Start a blackout now lasting this long (s), &gt;= 0.</field>
      <field type="uint8_t" name="reset">1 = first return to no impairment (all parameters at their defaults), 0 = no reset.</field>
      <field type="float" name="jitter_corr">Lag-1 autocorrelation of successive jitter draws, 0..1 (exclusive).</field>
      <field type="uint16_t" name="queue_limit">Maximum number of packets inside the link, &gt;= 1.</field>
    </message>
    <message id="25002" name="WAVEHIL_LINK_STATS">
      <description>Statistics of one direction of the network-impairment shim, published by the shim. Counters are cumulative since the shim started.</description>
      <field type="uint64_t" name="time_usec" units="us">Shim clock (us).</field>
      <field type="uint8_t" name="vehicle_id">Vehicle whose link this is.</field>
      <field type="uint8_t" name="direction" enum="WAVEHIL_DIRECTION">0 = up, 1 = down.</field>
      <field type="uint32_t" name="sent">Packets offered to the link.</field>
      <field type="uint32_t" name="delivered">Copies delivered (duplicates included).</field>
      <field type="uint32_t" name="dropped">Packets dropped (loss + blackout + queue).</field>
      <field type="uint32_t" name="duplicated">Duplicate copies created.</field>
      <field type="uint32_t" name="reordered">Deliveries that overtook an earlier packet.</field>
      <field type="uint32_t" name="corrupted">Delivered copies with a flipped bit.</field>
      <field type="uint32_t" name="in_flight">Copies accepted but not yet delivered.</field>
      <field type="float" name="delay_p50_ms" units="ms">Median delay of delivered copies (ms).</field>
      <field type="float" name="delay_p99_ms" units="ms">99th percentile delay of delivered copies (ms).</field>
      <field type="float" name="delay_mean_ms" units="ms">Mean delay of delivered copies (ms).</field>
      <field type="float" name="delay_ms" units="ms">Configured base delay (ms).</field>
      <field type="float" name="jitter_ms" units="ms">Configured jitter scale (ms).</field>
      <field type="float" name="loss">Configured mean loss probability, 0..1.</field>
      <field type="uint8_t" name="blackout_active">1 = a blackout is in progress.</field>
      <field type="uint32_t" name="loss_dropped">Drops by the loss model (or trace).</field>
      <field type="uint32_t" name="blackout_dropped">Drops by blackouts.</field>
      <field type="uint32_t" name="queue_dropped">Drops by the queue limit.</field>
    </message>
    <message id="25003" name="WAVEHIL_LOOP_STATUS">
      <description>Vehicle-side status of the networked loop, at telemetry rate.</description>
      <field type="uint64_t" name="time_usec" units="us">Vehicle clock (us).</field>
      <field type="uint8_t" name="vehicle_id">Vehicle id.</field>
      <field type="uint8_t" name="controller" enum="WAVEHIL_CONTROLLER">Loop in use.</field>
      <field type="uint8_t" name="receiver" enum="WAVEHIL_RECEIVER">Receiver policy of the down stream.</field>
      <field type="uint8_t" name="model" enum="WAVEHIL_MODEL">Backstepping design model.</field>
      <field type="uint8_t" name="verdict" enum="WAVEHIL_VERDICT">Current health verdict.</field>
      <field type="float" name="epsilon">Wave impedance epsilon (&gt; 0).</field>
      <field type="float" name="period_ms" units="ms">Network period T_N (ms).</field>
      <field type="float[4]" name="ubar">Passive input u-bar (N, E, D, yaw channels), generalised units.</field>
      <field type="float[4]" name="vbar">Passive output v-bar (N, E, D, yaw channels), generalised units (m, m, m, rad at steady state).</field>
      <field type="float" name="storage">Backstepping storage V = v^T v / 2, generalised energy units.</field>
      <field type="float" name="lemma1_margin">Lemma 1 margin: -eps_b |v-bar|^2 + v-bar^T u-bar - dV/dt (&gt;= 0 when Lemma 1 holds).</field>
      <field type="float[4]" name="rotor_thrust" units="N">Rotor thrusts T_1..T_4 (N).</field>
      <field type="uint8_t" name="saturated">Bitmask of rotors whose thrust command is saturated (bit i = rotor i+1).</field>
      <field type="double" name="up_sent_energy">Cumulative energy of the up samples sent.</field>
      <field type="double" name="down_emitted_energy">Cumulative energy the down receiver emitted.</field>
      <field type="double" name="down_known_energy">Largest down E_s the vehicle has received (emitted must stay &lt;= this for a passive receiver).</field>
      <field type="float" name="step_late_p99_us" units="us">99th percentile lateness of the vehicle step (us).</field>
      <field type="uint32_t" name="steps">Vehicle steps taken.</field>
      <field type="uint16_t" name="playout_d">Playout depth D in network periods (receiver = playout), else 0.</field>
      <extensions/>
      <field type="uint8_t" name="failsafe" enum="WAVEHIL_FAILSAFE">Link-loss failsafe state.</field>
      <field type="float" name="link_silence_s" units="s">Time since the last valid downlink sample (s).</field>
    </message>
    <message id="25004" name="WAVEHIL_GROUND_STATUS">
      <description>Ground-station status of the networked loop, at telemetry rate.</description>
      <field type="uint64_t" name="time_usec" units="us">Ground-station clock (us).</field>
      <field type="uint8_t" name="vehicle_id">Vehicle id.</field>
      <field type="uint8_t" name="controller" enum="WAVEHIL_CONTROLLER">Loop in use.</field>
      <field type="uint8_t" name="receiver" enum="WAVEHIL_RECEIVER">Receiver policy of the up stream.</field>
      <field type="float" name="epsilon">Wave impedance epsilon (&gt; 0).</field>
      <field type="float[4]" name="setpoint">Setpoint (N, E, D in m, yaw in rad).</field>
      <field type="double" name="up_emitted_energy">Cumulative energy the up receiver emitted.</field>
      <field type="double" name="up_known_energy">Largest up E_s the ground station has received.</field>
      <field type="double" name="down_sent_energy">Cumulative energy of the down samples sent.</field>
      <field type="uint32_t" name="ticks">Ground-station network ticks taken.</field>
      <field type="uint32_t" name="rejected">Received frames rejected (all reasons).</field>
      <field type="uint16_t" name="playout_d">Playout depth D in network periods (receiver = playout), else 0.</field>
    </message>
    <message id="25005" name="WAVEHIL_MODE">
      <description>Request to switch the loop of one vehicle. Fields with their "unchanged" value leave the current setting.</description>
      <field type="uint8_t" name="vehicle_id">Vehicle to switch.</field>
      <field type="uint8_t" name="controller">WAVEHIL_CONTROLLER value, 255 = unchanged.</field>
      <field type="uint8_t" name="receiver">WAVEHIL_RECEIVER value, 255 = unchanged.</field>
      <field type="float" name="epsilon">New wave impedance epsilon (&gt; 0); NaN or 0 = unchanged.</field>
      <field type="uint16_t" name="playout_d">Playout depth D in network periods, 65535 = unchanged.</field>
    </message>
  </messages>
</mavlink>
