//! Checks the controller's RSI files in `robot/kuka/` against the codec:
//! `TandemRsi.xml` (the Ethernet object's configuration) sends exactly the
//! elements the robot document has and receives exactly what the endpoint's
//! answer writes, with fitting types and distinct outputs; `TandemRsi.rsix`
//! and `TandemFollow.rsix` (the contexts of fine corrections and of a
//! coordinated move) name that file, stop at the simulated controller's late
//! limit, correct in the TOOL frame within the PC's totals (`Limits::TANDEM`,
//! `Limits::FOLLOW`), and wire each RECEIVE output to the object that uses
//! it.
#![allow(clippy::unwrap_used)]

use std::collections::{BTreeMap, BTreeSet};

use geom::frame::Kuka;
use quick_xml::Reader;
use quick_xml::events::{BytesStart, Event};
use rsi::{Answer, AnswerLayout, Label, Limits, RobotDoc, RsiRobotSim, SimConfig};

fn path(file: &str) -> String {
    format!("{}/../../robot/kuka/{file}", env!("CARGO_MANIFEST_DIR"))
}

/// One element: its path from the root and its attributes, and its text.
struct Node {
    path: String,
    attrs: BTreeMap<String, String>,
    text: String,
}

fn attrs(e: &BytesStart<'_>) -> BTreeMap<String, String> {
    e.attributes()
        .map(|a| {
            let a = a.unwrap();
            (
                String::from_utf8(a.key.local_name().as_ref().to_vec()).unwrap(),
                a.unescape_value().unwrap().into_owned(),
            )
        })
        .collect()
}

fn read(file: &str) -> Vec<Node> {
    let xml = std::fs::read_to_string(path(file)).unwrap();
    let mut reader = Reader::from_str(&xml);
    let mut stack: Vec<String> = Vec::new();
    let mut nodes: Vec<Node> = Vec::new();
    let mut open: Vec<usize> = Vec::new();
    loop {
        match reader.read_event().unwrap() {
            Event::Start(e) => {
                stack.push(String::from_utf8(e.local_name().as_ref().to_vec()).unwrap());
                nodes.push(Node {
                    path: stack.join("/"),
                    attrs: attrs(&e),
                    text: String::new(),
                });
                open.push(nodes.len() - 1);
            }
            Event::Empty(e) => {
                let name = String::from_utf8(e.local_name().as_ref().to_vec()).unwrap();
                nodes.push(Node {
                    path: format!("{}/{name}", stack.join("/")),
                    attrs: attrs(&e),
                    text: String::new(),
                });
            }
            Event::Text(t) => {
                if let Some(i) = open.last() {
                    nodes[*i].text.push_str(t.decode().unwrap().trim());
                }
            }
            Event::End(_) => {
                stack.pop();
                open.pop();
            }
            Event::Eof => break,
            _ => {}
        }
    }
    assert!(stack.is_empty(), "{file}: unbalanced");
    nodes
}

fn text<'a>(nodes: &'a [Node], p: &str) -> &'a str {
    &nodes
        .iter()
        .find(|n| n.path == p)
        .unwrap_or_else(|| panic!("no {p}"))
        .text
}

fn elements<'a>(nodes: &'a [Node], list: &str) -> Vec<&'a BTreeMap<String, String>> {
    let p = format!("ROOT/{list}/ELEMENTS/ELEMENT");
    nodes
        .iter()
        .filter(|n| n.path == p)
        .map(|n| &n.attrs)
        .collect()
}

/// The element names of a document (its root's children).
fn children(xml: &[u8]) -> BTreeSet<String> {
    let mut reader = Reader::from_reader(xml);
    let mut depth = 0;
    let mut out = BTreeSet::new();
    loop {
        match reader.read_event().unwrap() {
            Event::Start(e) => {
                if depth == 1 {
                    out.insert(String::from_utf8(e.name().as_ref().to_vec()).unwrap());
                }
                depth += 1;
            }
            Event::Empty(e) if depth == 1 => {
                out.insert(String::from_utf8(e.name().as_ref().to_vec()).unwrap());
            }
            Event::End(_) => depth -= 1,
            Event::Eof => break,
            _ => {}
        }
    }
    out
}

/// RECEIVE tags of an encoded answer: `Element.Attr` for attributes,
/// `Element` for text elements; `IPOC` is RSI's own.
fn receive_tags(xml: &[u8]) -> BTreeSet<String> {
    let mut reader = Reader::from_reader(xml);
    let mut out = BTreeSet::new();
    loop {
        match reader.read_event().unwrap() {
            Event::Empty(e) => {
                let name = String::from_utf8(e.name().as_ref().to_vec()).unwrap();
                for k in attrs(&e).keys() {
                    out.insert(format!("{name}.{k}"));
                }
            }
            Event::Start(e) => {
                let name = String::from_utf8(e.name().as_ref().to_vec()).unwrap();
                if name != "Sen" && name != "IPOC" {
                    out.insert(name);
                }
            }
            Event::Eof => break,
            _ => {}
        }
    }
    out
}

#[test]
fn the_ethernet_configuration_matches_the_codec() {
    let nodes = read("TandemRsi.xml");
    assert_eq!(text(&nodes, "ROOT/CONFIG/SENTYPE"), rsi::endpoint::SEN_TYPE);
    assert_eq!(text(&nodes, "ROOT/CONFIG/ONLYSEND"), "FALSE");
    let port: u16 = text(&nodes, "ROOT/CONFIG/PORT").parse().unwrap();
    assert_eq!(port, rsi::endpoint::DEFAULT_PORT);
    assert!(!text(&nodes, "ROOT/CONFIG/IP_NUMBER").is_empty());

    // SEND: RSI's built-ins, each an element of the robot document.
    let send: BTreeSet<String> = elements(&nodes, "SEND")
        .iter()
        .map(|a| {
            assert_eq!(a["INDX"], "INTERNAL");
            let tag = a["TAG"].strip_prefix("DEF_").unwrap().to_string();
            let ty = if tag == "Delay" { "LONG" } else { "DOUBLE" };
            assert_eq!(a["TYPE"], ty, "{tag}");
            tag
        })
        .collect();
    let codec: BTreeSet<String> = rsi::robot::ELEMENTS
        .iter()
        .filter(|e| **e != "IPOC")
        .map(|e| e.to_string())
        .collect();
    assert_eq!(send, codec, "SEND against robot::ELEMENTS");
    // ... and what the simulated controller sends.
    let mut sim = RsiRobotSim::new(SimConfig {
        external: Some([0.0; 6]),
        ..SimConfig::default()
    })
    .unwrap();
    let mut buf = [0u8; 4096];
    let n = sim.next_document(&mut buf).unwrap();
    let mut sent = children(&buf[..n]);
    assert!(sent.remove("IPOC"));
    assert_eq!(sent, send, "the simulated controller sends the SEND list");
    RobotDoc::default().decode(&buf[..n]).unwrap();

    // RECEIVE: exactly what the endpoint's Tandem answer writes.
    let receive = elements(&nodes, "RECEIVE");
    let tags: BTreeSet<String> = receive.iter().map(|a| a["TAG"].clone()).collect();
    let layout = AnswerLayout::TANDEM;
    let answer = Answer {
        sen_type: Label::new(rsi::endpoint::SEN_TYPE).unwrap(),
        rkorr: layout.rkorr.then(Kuka::default),
        ak: layout.ak.then_some([0.0; 6]),
        dio: layout.dio.then_some(0),
        stop: layout.stop.then_some(false),
        ipoc: 1,
    };
    let n = answer.encode(&mut buf).unwrap();
    assert_eq!(tags, receive_tags(&buf[..n]), "RECEIVE against the answer");
    let mut indices = BTreeSet::new();
    for a in &receive {
        let tag = a["TAG"].as_str();
        let ty = match tag {
            "DiO" => "LONG",
            "Stop" => "BOOL",
            _ => "DOUBLE",
        };
        assert_eq!(a["TYPE"], ty, "{tag}");
        // RKorr held (under #ABSOLUTE the whole correction; a LeadLin's
        // increments are all zero), the end flag and Stop never.
        let hold = if tag.starts_with("RKorr") { "1" } else { "0" };
        assert_eq!(
            a["HOLDON"], hold,
            "{tag}: a missing answer must not move the robot back or end it"
        );
        assert!(
            indices.insert(a["INDX"].parse::<u32>().unwrap()),
            "{tag}: INDX twice"
        );
    }
    assert_eq!(indices, (1..=receive.len() as u32).collect());
}

/// The context's objects by id: (type, parameters by name, inputs as
/// (input index, source object, source output index)).
type Objects = BTreeMap<String, (String, BTreeMap<String, String>, Vec<(u32, String, u32)>)>;

fn objects(file: &str) -> Objects {
    let nodes = read(file);
    let mut out: Objects = BTreeMap::new();
    let mut current = String::new();
    for n in &nodes {
        match n.path.as_str() {
            "RsiContext/RsiObjects/RsiObject" => {
                current = n.attrs["ObjId"].clone();
                out.insert(
                    current.clone(),
                    (n.attrs["ObjType"].clone(), BTreeMap::new(), Vec::new()),
                );
            }
            "RsiContext/RsiObjects/RsiObject/Parameters/Parameter" => {
                let o = out.get_mut(&current).unwrap();
                let old =
                    o.1.insert(n.attrs["Name"].clone(), n.attrs["ParamValue"].clone());
                assert!(old.is_none(), "{current}: {} twice", n.attrs["Name"]);
            }
            "RsiContext/RsiObjects/RsiObject/Inputs/Input" => {
                out.get_mut(&current).unwrap().2.push((
                    n.attrs["InIdx"].parse().unwrap(),
                    n.attrs["OutObjId"].clone(),
                    n.attrs["OutIdx"].parse().unwrap(),
                ));
            }
            _ => {}
        }
    }
    out
}

#[test]
fn the_context_matches_the_configuration_and_the_limits() {
    check_context("TandemRsi.rsix", Limits::TANDEM);
}

#[test]
fn the_follow_context_matches_the_configuration_and_the_follow_limits() {
    check_context("TandemFollow.rsix", Limits::FOLLOW);
}

/// `file` (a context) against the Ethernet configuration, the codec and
/// the PC's limits `l`.
fn check_context(file: &str, l: Limits) {
    let objects = objects(file);
    let ethernet: Vec<_> = objects
        .iter()
        .filter(|(_, (ty, _, _))| ty == "Ethernet")
        .collect();
    assert_eq!(ethernet.len(), 1);
    let (eth_id, (_, eth, _)) = ethernet[0];
    assert_eq!(eth["ConfigFile"], "TandemRsi.xml");
    let timeout: u64 = eth["Timeout"].parse().unwrap();
    assert_eq!(timeout, rsi::robot_sim::DEFAULT_LATE_LIMIT);
    let precision: u8 = eth["Precision"].parse().unwrap();
    assert_eq!(precision, SimConfig::default().precision);
    // Every input comes from an object of the context.
    for (id, (_, _, inputs)) in &objects {
        for (_, from, _) in inputs {
            assert!(objects.contains_key(from), "{id} reads from {from}");
        }
    }
    // The Ethernet outputs by RECEIVE tag (0-based: INDX - 1).
    let nodes = read("TandemRsi.xml");
    let out_of: BTreeMap<String, u32> = elements(&nodes, "RECEIVE")
        .iter()
        .map(|a| (a["TAG"].clone(), a["INDX"].parse::<u32>().unwrap() - 1))
        .collect();
    let of_type = |ty: &str| {
        let found: Vec<_> = objects.values().filter(|o| o.0 == ty).collect();
        assert_eq!(found.len(), 1, "one {ty}");
        found[0]
    };
    let (_, pos, pos_in) = of_type("PosCorr");
    for (i, axis) in ["X", "Y", "Z", "A", "B", "C"].iter().enumerate() {
        let want = (i as u32, eth_id.clone(), out_of[&format!("RKorr.{axis}")]);
        assert!(pos_in.contains(&want), "PosCorr input {i} is RKorr.{axis}");
    }
    assert_eq!(pos["RefCorrSys"], "3", "corrections in the TOOL frame");
    for axis in ["X", "Y", "Z"] {
        let lower: f64 = pos[&format!("LowerLim{axis}")].parse().unwrap();
        let upper: f64 = pos[&format!("UpperLim{axis}")].parse().unwrap();
        assert_eq!((lower, upper), (-l.total_mm, l.total_mm), "{axis}");
    }
    let rot: f64 = pos["MaxRotAngle"].parse().unwrap();
    assert_eq!(rot, l.total_deg);
    let (_, mon, _) = of_type("PosCorrMon");
    assert!(mon["MaxTrans"].parse::<f64>().unwrap() >= l.total_mm * 3f64.sqrt());
    assert!(mon["MaxRotAngle"].parse::<f64>().unwrap() > l.total_deg);
    let (_, dig, dig_in) = of_type("Map2DigOut");
    assert_eq!(dig_in, &vec![(0, eth_id.clone(), out_of["DiO"])]);
    assert_eq!(dig["DataType"], "2", "16 outputs (Int16)");
    let (_, stop, stop_in) = of_type("Stop");
    assert_eq!(stop_in, &vec![(0, eth_id.clone(), out_of["Stop"])]);
    assert_eq!(stop["Mode"], "4", "ExitMoveCorr");
}
