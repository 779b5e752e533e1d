<!--
  Tandem cell: configuration of the RSI Ethernet object (KUKA.RobotSensorInterface 4.x, KSS 8.x).
  Copy to C:\KRC\ROBOTER\Config\User\Common\SensorInterface\TandemRsi.xml, beside TandemRsi.rsix,
  whose Ethernet object names this file (ConfigFile).
  192.168.1.10 is a PLACEHOLDER for the cell PC's address on the RSI network: set it.
  The controller sends every cycle to IP_NUMBER:PORT and waits for the answer.
  The SEND and RECEIVE lists must match the codec in crates/rsi (crates/rsi/tests/config.rs checks it).
-->
<ROOT>
  <CONFIG>
    <IP_NUMBER>192.168.1.10</IP_NUMBER>
    <PORT>59152</PORT>
    <!-- The answer's <Sen Type="...">: rsi::endpoint::SEN_TYPE. -->
    <SENTYPE>Tandem</SENTYPE>
    <!-- FALSE: the controller expects an answer every cycle and counts a missing one as late. -->
    <ONLYSEND>FALSE</ONLYSEND>
  </CONFIG>
  <!-- What the controller sends: RSI's built-in elements (INDX="INTERNAL"); IPOC is always sent. -->
  <SEND>
    <ELEMENTS>
      <ELEMENT TAG="DEF_RIst" TYPE="DOUBLE" INDX="INTERNAL"/>
      <ELEMENT TAG="DEF_RSol" TYPE="DOUBLE" INDX="INTERNAL"/>
      <ELEMENT TAG="DEF_AIPos" TYPE="DOUBLE" INDX="INTERNAL"/>
      <ELEMENT TAG="DEF_ASPos" TYPE="DOUBLE" INDX="INTERNAL"/>
      <ELEMENT TAG="DEF_EIPos" TYPE="DOUBLE" INDX="INTERNAL"/>
      <ELEMENT TAG="DEF_ESPos" TYPE="DOUBLE" INDX="INTERNAL"/>
      <ELEMENT TAG="DEF_Delay" TYPE="LONG" INDX="INTERNAL"/>
    </ELEMENTS>
  </SEND>
  <!-- What the controller reads from the answer, each on the Ethernet object's output INDX.
       HOLDON="1" on RKorr: a late or missing answer keeps the last value. Under RSI_ON(#ABSOLUTE)
       (a Follow, a Correct) RKorr is the whole correction, so the robot holds where the last answer
       put it (a value of 0 would send it back to its pose at RSI_ON). Under RSI_ON(#RELATIVE) (a
       LeadLin) RKorr is an increment, and the cell PC answers a LeadLin with zero increments only:
       the value kept is 0. HOLDON="0" on DiO: a missing answer never shows the PC's end flag (bit 0,
       $OUT[801], set with Stop 1 in the answers that end a Follow or a Correct), and on Stop. -->
  <RECEIVE>
    <ELEMENTS>
      <ELEMENT TAG="RKorr.X" TYPE="DOUBLE" INDX="1" HOLDON="1"/>
      <ELEMENT TAG="RKorr.Y" TYPE="DOUBLE" INDX="2" HOLDON="1"/>
      <ELEMENT TAG="RKorr.Z" TYPE="DOUBLE" INDX="3" HOLDON="1"/>
      <ELEMENT TAG="RKorr.A" TYPE="DOUBLE" INDX="4" HOLDON="1"/>
      <ELEMENT TAG="RKorr.B" TYPE="DOUBLE" INDX="5" HOLDON="1"/>
      <ELEMENT TAG="RKorr.C" TYPE="DOUBLE" INDX="6" HOLDON="1"/>
      <ELEMENT TAG="DiO" TYPE="LONG" INDX="7" HOLDON="0"/>
      <ELEMENT TAG="Stop" TYPE="BOOL" INDX="8" HOLDON="0"/>
    </ELEMENTS>
  </RECEIVE>
</ROOT>
