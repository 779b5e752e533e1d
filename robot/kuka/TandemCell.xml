<?xml version="1.0" encoding="utf-8"?>
<!--
  Tandem cell: EthernetKRL channel "TandemCell" of one KR C4 controller.
  Copy to C:\KRC\ROBOTER\Config\User\Common\EthernetKRL\TandemCell.xml (EthernetKRL 2.2+).
  The controller is the client; the cell PC (the Tandem server) is the external system.
  192.168.1.10 is a PLACEHOLDER for the cell PC's address on the robot network: set it.
  The tag lists below must match proto::eki::RECEIVE_TAGS / SEND_TAGS
  (crates/proto/tests/eki_config.rs checks it).
-->
<ETHERNETKRL>
  <CONFIGURATION>
    <EXTERNAL>
      <IP>192.168.1.10</IP>
      <PORT>54600</PORT>
      <TYPE>Server</TYPE>
    </EXTERNAL>
    <INTERNAL>
      <ENVIRONMENT>Program</ENVIRONMENT>
      <!-- At most 16 unread messages per element; one more closes the connection. -->
      <BUFFERING Mode="FIFO" Limit="16"/>
      <!-- Largest message in bytes (proto::eki::MAX_MESSAGE); a larger one closes the connection. -->
      <BUFFSIZE Limit="16384"/>
      <TIMEOUT Connect="60000"/>
      <!-- $OUT[666] is TRUE while connected; its falling edge makes tandem_cell.src reconnect. -->
      <ALIVE Set_Out="666" Ping="200"/>
      <PROTOCOL>TCP</PROTOCOL>
    </INTERNAL>
  </CONFIGURATION>
  <RECEIVE>
    <XML>
      <!-- $FLAG[998] is set when a whole <Tandem> message has arrived. -->
      <!-- Types (Tandem/Cmd/@Type): Move, LeadLin, Follow and Correct (corrected
           motion: a LeadLin has a Move's attributes but Motion, a Follow and a
           Correct Id and StartAt), EndFollow, Stop, Hold, Resume, Ping, Heartbeat,
           TimeRequest, Welcome, Refused. The elements below serve them all: the
           commands of corrected motion need none of their own. -->
      <ELEMENT Tag="Tandem" Set_Flag="998"/>
      <ELEMENT Tag="Tandem/Cmd/@Type" Type="STRING"/>
      <ELEMENT Tag="Tandem/Cmd/@Seq" Type="INT"/>
      <ELEMENT Tag="Tandem/Cmd/@Time" Type="REAL"/>
      <ELEMENT Tag="Tandem/Cmd/@Addr" Type="INT"/>
      <ELEMENT Tag="Tandem/Cmd/@Id" Type="INT"/>
      <ELEMENT Tag="Tandem/Cmd/@X" Type="REAL"/>
      <ELEMENT Tag="Tandem/Cmd/@Y" Type="REAL"/>
      <ELEMENT Tag="Tandem/Cmd/@Z" Type="REAL"/>
      <ELEMENT Tag="Tandem/Cmd/@A" Type="REAL"/>
      <ELEMENT Tag="Tandem/Cmd/@B" Type="REAL"/>
      <ELEMENT Tag="Tandem/Cmd/@C" Type="REAL"/>
      <!-- E6POS Status and Turn of the target; -1 and -1 for a move without a configuration. -->
      <ELEMENT Tag="Tandem/Cmd/@S" Type="INT"/>
      <ELEMENT Tag="Tandem/Cmd/@T" Type="INT"/>
      <ELEMENT Tag="Tandem/Cmd/@E1" Type="REAL"/>
      <ELEMENT Tag="Tandem/Cmd/@Motion" Type="STRING"/>
      <ELEMENT Tag="Tandem/Cmd/@Speed" Type="REAL"/>
      <ELEMENT Tag="Tandem/Cmd/@StartAt" Type="REAL"/>
      <ELEMENT Tag="Tandem/Cmd/@T0" Type="STRING"/>
      <ELEMENT Tag="Tandem/Cmd/@HeartbeatMs" Type="INT"/>
      <ELEMENT Tag="Tandem/Cmd/@Text" Type="STRING"/>
    </XML>
  </RECEIVE>
  <SEND>
    <XML>
      <ELEMENT Tag="Robot/Msg/@Type"/>
      <ELEMENT Tag="Robot/Msg/@Addr"/>
      <ELEMENT Tag="Robot/Msg/@Seq"/>
      <ELEMENT Tag="Robot/Msg/@Time"/>
      <ELEMENT Tag="Robot/Msg/@AckSeq"/>
      <ELEMENT Tag="Robot/Msg/@Id"/>
      <ELEMENT Tag="Robot/Msg/@Started"/>
      <ELEMENT Tag="Robot/Msg/@Duration"/>
      <ELEMENT Tag="Robot/Msg/@A1"/>
      <ELEMENT Tag="Robot/Msg/@A2"/>
      <ELEMENT Tag="Robot/Msg/@A3"/>
      <ELEMENT Tag="Robot/Msg/@A4"/>
      <ELEMENT Tag="Robot/Msg/@A5"/>
      <ELEMENT Tag="Robot/Msg/@A6"/>
      <ELEMENT Tag="Robot/Msg/@X"/>
      <ELEMENT Tag="Robot/Msg/@Y"/>
      <ELEMENT Tag="Robot/Msg/@Z"/>
      <ELEMENT Tag="Robot/Msg/@A"/>
      <ELEMENT Tag="Robot/Msg/@B"/>
      <ELEMENT Tag="Robot/Msg/@C"/>
      <ELEMENT Tag="Robot/Msg/@E1"/>
      <ELEMENT Tag="Robot/Msg/@State"/>
      <ELEMENT Tag="Robot/Msg/@Err"/>
      <ELEMENT Tag="Robot/Msg/@Mode"/>
      <ELEMENT Tag="Robot/Msg/@Code"/>
      <ELEMENT Tag="Robot/Msg/@Text"/>
      <ELEMENT Tag="Robot/Msg/@T0"/>
      <ELEMENT Tag="Robot/Msg/@T1"/>
      <ELEMENT Tag="Robot/Msg/@T2"/>
    </XML>
  </SEND>
</ETHERNETKRL>
