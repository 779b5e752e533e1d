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
       RKorr is an increment under RSI_ON(#RELATIVE) (a LeadLin): HOLDON="0" makes a missing value 0,
       never a repeat of the last increment. Under RSI_ON(#ABSOLUTE) (a Follow, a Correct) RKorr is the
       whole correction, and a missing value 0 would be no correction at all (the pose at RSI_ON): what
       the controller does with a late answer there is to be checked on the controller (the simulated
       controller keeps the last correction). DiO (16 outputs as one integer) keeps its last value; its
       bit 0 ($OUT[801]) is the PC's end flag, set with Stop 1. -->
  <RECEIVE>
    <ELEMENTS>
      <ELEMENT TAG="RKorr.X" TYPE="DOUBLE" INDX="1" HOLDON="0"/>
      <ELEMENT TAG="RKorr.Y" TYPE="DOUBLE" INDX="2" HOLDON="0"/>
      <ELEMENT TAG="RKorr.Z" TYPE="DOUBLE" INDX="3" HOLDON="0"/>
      <ELEMENT TAG="RKorr.A" TYPE="DOUBLE" INDX="4" HOLDON="0"/>
      <ELEMENT TAG="RKorr.B" TYPE="DOUBLE" INDX="5" HOLDON="0"/>
      <ELEMENT TAG="RKorr.C" TYPE="DOUBLE" INDX="6" HOLDON="0"/>
      <ELEMENT TAG="DiO" TYPE="LONG" INDX="7" HOLDON="1"/>
      <ELEMENT TAG="Stop" TYPE="BOOL" INDX="8" HOLDON="0"/>
    </ELEMENTS>
  </RECEIVE>
</ROOT>
