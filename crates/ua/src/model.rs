//! The address space: the Robotics companion specification's shape (OPC
//! 40010-1) built from plain objects and variables in the cell's own
//! namespace, the `Cell` object with its methods, and the mapping from a
//! [`Snapshot`] to the variables' values.
//!
//! Owns the node ids and browse names; does not own how values reach the
//! server (see the `sync` module) nor who may call the methods (see `methods`).

use control::{CellState, Command, Snapshot};
use opcua::server::address_space::{
    AccessLevel, AddressSpace, MethodBuilder, ObjectBuilder, ReferenceDirection, VariableBuilder,
};
use opcua::types::{
    DataTypeId, DataValue, NodeId, ObjectId, ObjectTypeId, QualifiedName, ReferenceTypeId,
    StatusCode, UAString, VariableTypeId, Variant,
};

/// The namespace of every Tandem node and browse name.
pub const NAMESPACE_URI: &str = "urn:tandem:cell";

/// The robots, by their address code (robot 1 is `Robot1`).
pub const ROBOTS: [u16; 2] = [1, 2];

/// The axes of each robot: six joints (degrees) and the rail (mm).
pub const AXES: [&str; 7] = ["A1", "A2", "A3", "A4", "A5", "A6", "E1"];

/// The execution mode the cell runs its program in (it has no step mode).
pub const EXECUTION_MODE: &str = "CONTINUOUS";

/// A method on the `Cell` object and the command it sends.
pub const METHODS: [(&str, Command); 4] = [
    ("Start", Command::Start),
    ("Hold", Command::Hold),
    ("Resume", Command::Resume),
    ("Abort", Command::Abort),
];

/// The method that loads a job (a program offered and the panel's serial:
/// `control::Hub::request_job`), beside [`METHODS`].
pub const LOAD_JOB: &str = "LoadJob";

/// The string id of a method's node (`Cell.Hold`).
pub fn method_id(name: &str) -> String {
    format!("Cell.{name}")
}

/// One variable: its string id, browse name, parent's string id and data type.
struct VarSpec {
    id: String,
    name: &'static str,
    parent: String,
    data_type: DataTypeId,
}

fn var(
    id: impl Into<String>,
    name: &'static str,
    parent: impl Into<String>,
    data_type: DataTypeId,
) -> VarSpec {
    VarSpec {
        id: id.into(),
        name,
        parent: parent.into(),
        data_type,
    }
}

/// Every variable, in the order [`values`] returns their values.
fn variables() -> Vec<VarSpec> {
    use DataTypeId::{Boolean, Double, String as Str, UInt32};
    let mut v = Vec::new();
    for r in ROBOTS {
        for axis in AXES {
            v.push(var(
                format!("Robot{r}.{axis}.ActualPosition"),
                "ActualPosition",
                format!("Robot{r}.{axis}.ParameterSet"),
                Double,
            ));
        }
        let set = format!("Robot{r}.ParameterSet");
        v.push(var(
            format!("Robot{r}.SpeedOverride"),
            "SpeedOverride",
            set.clone(),
            Double,
        ));
        v.push(var(
            format!("Robot{r}.OnPath"),
            "OnPath",
            set.clone(),
            Boolean,
        ));
        v.push(var(
            format!("Robot{r}.InControl"),
            "InControl",
            set,
            Boolean,
        ));
    }
    let task = "TaskControl1.ParameterSet";
    v.push(var(
        "TaskControl1.TaskProgramName",
        "TaskProgramName",
        task,
        Str,
    ));
    v.push(var(
        "TaskControl1.TaskProgramLoaded",
        "TaskProgramLoaded",
        task,
        Boolean,
    ));
    v.push(var(
        "TaskControl1.ExecutionMode",
        "ExecutionMode",
        task,
        Str,
    ));
    let safety = "SafetyState1.ParameterSet";
    v.push(var(
        "SafetyState1.OperationalMode",
        "OperationalMode",
        safety,
        Str,
    ));
    v.push(var(
        "SafetyState1.EmergencyStop",
        "EmergencyStop",
        safety,
        Boolean,
    ));
    v.push(var(
        "SafetyState1.ProtectiveStop",
        "ProtectiveStop",
        safety,
        Boolean,
    ));
    v.push(var("Cell.State", "State", "Cell", Str));
    v.push(var("Cell.Message", "Message", "Cell", Str));
    v.push(var("Cell.CurrentHole", "CurrentHole", "Cell", Str));
    v.push(var("Cell.CurrentStep", "CurrentStep", "Cell", Str));
    v.push(var("Cell.HolesTotal", "HolesTotal", "Cell", UInt32));
    v.push(var("Cell.HolesDone", "HolesDone", "Cell", UInt32));
    v.push(var(
        "Cell.HolesNeedingInspection",
        "HolesNeedingInspection",
        "Cell",
        UInt32,
    ));
    v.push(var("Cell.HolesSkipped", "HolesSkipped", "Cell", UInt32));
    v.push(var("Cell.Roles", "Roles", "Cell", Str));
    v.push(var("Cell.PanelSerial", "PanelSerial", "Cell", Str));
    v.push(var("Cell.RemainingTime", "RemainingTime", "Cell", Double));
    v
}

fn text(s: &str) -> Variant {
    Variant::String(UAString::from(s))
}

/// The id of the operating mode's variable.
const MODE_ID: &str = "SafetyState1.OperationalMode";

/// The status code variable `id` is served with when its value for `s` is
/// `value`: `BadWaitingForInitialData` for a value not known yet (an E-stop
/// state the runner has not read, a mode no robot has reported: no value),
/// `Uncertain` for the operating mode while the two robots report
/// different ones (the value then names each), `Good` otherwise.
pub fn status(s: &Snapshot, id: &str, value: &Variant) -> StatusCode {
    if matches!(value, Variant::Empty) {
        return StatusCode::BadWaitingForInitialData;
    }
    let first = s.robots.first().and_then(|r| r.mode);
    if id == MODE_ID && s.robots.iter().any(|r| r.mode != first) {
        return StatusCode::Uncertain;
    }
    StatusCode::Good
}

/// The values of every variable for `s`, as (string id, value), in a fixed
/// order. A robot missing from the snapshot keeps NaN positions and false
/// flags; a safety state not known yet is [`Variant::Empty`] (see
/// [`status`]).
pub fn values(s: &Snapshot) -> Vec<(String, Variant)> {
    let mut out = Vec::with_capacity(64);
    for r in ROBOTS {
        let robot = s.robots.iter().find(|v| v.address == r);
        for (i, axis) in AXES.iter().enumerate() {
            let position = robot
                .map(|v| match v.joints_deg.get(i) {
                    Some(deg) => *deg,
                    None => v.e1_mm,
                })
                .unwrap_or(f64::NAN);
            out.push((
                format!("Robot{r}.{axis}.ActualPosition"),
                Variant::Double(position),
            ));
        }
        let connected = robot.is_some_and(|v| v.connected);
        let speed = robot.map(|v| v.speed_override * 100.0).unwrap_or(0.0);
        out.push((format!("Robot{r}.SpeedOverride"), Variant::Double(speed)));
        out.push((
            format!("Robot{r}.OnPath"),
            Variant::Boolean(connected && s.state != CellState::Faulted),
        ));
        out.push((
            format!("Robot{r}.InControl"),
            Variant::Boolean(connected && s.emergency_stop != Some(true) && !s.protective_stop),
        ));
    }
    out.push(("TaskControl1.TaskProgramName".into(), text(&s.program)));
    out.push((
        "TaskControl1.TaskProgramLoaded".into(),
        Variant::Boolean(s.program_loaded),
    ));
    out.push(("TaskControl1.ExecutionMode".into(), text(EXECUTION_MODE)));
    // A safety state no source has published yet has no value (served
    // with a Bad status, see `status`), never a guess.
    out.push((
        MODE_ID.into(),
        s.operational_mode.as_deref().map_or(Variant::Empty, text),
    ));
    out.push((
        "SafetyState1.EmergencyStop".into(),
        s.emergency_stop.map_or(Variant::Empty, Variant::Boolean),
    ));
    out.push((
        "SafetyState1.ProtectiveStop".into(),
        Variant::Boolean(s.protective_stop),
    ));
    out.push(("Cell.State".into(), text(s.state.as_str())));
    out.push(("Cell.Message".into(), text(&s.message)));
    out.push((
        "Cell.CurrentHole".into(),
        text(s.current_hole.as_deref().unwrap_or("")),
    ));
    out.push((
        "Cell.CurrentStep".into(),
        text(s.current_step.map_or("", journal::Step::as_str)),
    ));
    out.push(("Cell.HolesTotal".into(), Variant::UInt32(s.counts.total)));
    out.push(("Cell.HolesDone".into(), Variant::UInt32(s.counts.done)));
    out.push((
        "Cell.HolesNeedingInspection".into(),
        Variant::UInt32(s.counts.needs_inspection),
    ));
    out.push((
        "Cell.HolesSkipped".into(),
        Variant::UInt32(s.counts.skipped),
    ));
    out.push(("Cell.Roles".into(), text(&s.roles())));
    out.push((
        "Cell.PanelSerial".into(),
        text(s.panel_serial.as_deref().unwrap_or("")),
    ));
    // Seconds left while a job runs; no value (a Bad status) when no
    // estimate is published.
    out.push((
        "Cell.RemainingTime".into(),
        s.progress
            .map_or(Variant::Empty, |p| Variant::Double(p.remaining_s)),
    ));
    out
}

/// Builds the nodes in namespace `ns` with the values of `initial`.
pub fn build(space: &mut AddressSpace, ns: u16, initial: &Snapshot) {
    let id = |s: &str| NodeId::new(ns, s.to_string());
    let object = |space: &mut AddressSpace,
                  sid: &str,
                  name: &str,
                  parent: NodeId,
                  folder: bool,
                  reference: ReferenceTypeId| {
        let type_id = if folder {
            ObjectTypeId::FolderType
        } else {
            ObjectTypeId::BaseObjectType
        };
        ObjectBuilder::new(&id(sid), QualifiedName::new(ns, name), name)
            .reference(parent, reference, ReferenceDirection::Inverse)
            .has_type_definition(type_id)
            .insert(space);
    };
    let objects: NodeId = ObjectId::ObjectsFolder.into();
    object(
        space,
        "DeviceSet",
        "DeviceSet",
        objects.clone(),
        false,
        ReferenceTypeId::Organizes,
    );
    object(
        space,
        "MotionDeviceSystem",
        "MotionDeviceSystem",
        id("DeviceSet"),
        false,
        ReferenceTypeId::Organizes,
    );
    let system = id("MotionDeviceSystem");
    object(
        space,
        "MotionDevices",
        "MotionDevices",
        system.clone(),
        true,
        ReferenceTypeId::HasComponent,
    );
    for r in ROBOTS {
        let robot = format!("Robot{r}");
        object(
            space,
            &robot,
            &format!("Robot{r}"),
            id("MotionDevices"),
            false,
            ReferenceTypeId::Organizes,
        );
        object(
            space,
            &format!("{robot}.Axes"),
            "Axes",
            id(&robot),
            true,
            ReferenceTypeId::HasComponent,
        );
        for axis in AXES {
            let a = format!("{robot}.{axis}");
            object(
                space,
                &a,
                axis,
                id(&format!("{robot}.Axes")),
                false,
                ReferenceTypeId::Organizes,
            );
            object(
                space,
                &format!("{a}.ParameterSet"),
                "ParameterSet",
                id(&a),
                false,
                ReferenceTypeId::HasComponent,
            );
        }
        object(
            space,
            &format!("{robot}.ParameterSet"),
            "ParameterSet",
            id(&robot),
            false,
            ReferenceTypeId::HasComponent,
        );
    }
    object(
        space,
        "Controllers",
        "Controllers",
        system.clone(),
        true,
        ReferenceTypeId::HasComponent,
    );
    object(
        space,
        "Controller1",
        "Controller1",
        id("Controllers"),
        false,
        ReferenceTypeId::Organizes,
    );
    object(
        space,
        "Controller1.TaskControls",
        "TaskControls",
        id("Controller1"),
        true,
        ReferenceTypeId::HasComponent,
    );
    object(
        space,
        "TaskControl1",
        "TaskControl1",
        id("Controller1.TaskControls"),
        false,
        ReferenceTypeId::Organizes,
    );
    object(
        space,
        "TaskControl1.ParameterSet",
        "ParameterSet",
        id("TaskControl1"),
        false,
        ReferenceTypeId::HasComponent,
    );
    object(
        space,
        "SafetyStates",
        "SafetyStates",
        system,
        true,
        ReferenceTypeId::HasComponent,
    );
    object(
        space,
        "SafetyState1",
        "SafetyState1",
        id("SafetyStates"),
        false,
        ReferenceTypeId::Organizes,
    );
    object(
        space,
        "SafetyState1.ParameterSet",
        "ParameterSet",
        id("SafetyState1"),
        false,
        ReferenceTypeId::HasComponent,
    );
    object(
        space,
        "Cell",
        "Cell",
        objects,
        false,
        ReferenceTypeId::Organizes,
    );

    let initial_values = values(initial);
    for (spec, (_, value)) in variables().into_iter().zip(initial_values) {
        let node = id(&spec.id);
        let code = status(initial, &spec.id, &value);
        VariableBuilder::new(&node, QualifiedName::new(ns, spec.name), spec.name)
            .component_of(id(&spec.parent))
            .has_type_definition(VariableTypeId::BaseDataVariableType)
            .data_type(spec.data_type)
            .value_rank(-1)
            .access_level(AccessLevel::CURRENT_READ)
            .user_access_level(AccessLevel::CURRENT_READ)
            .value(value.clone())
            .insert(space);
        if code != StatusCode::Good
            && let Some(opcua::server::address_space::NodeType::Variable(v)) = space.find_mut(&node)
        {
            v.set_data_value(DataValue {
                value: Some(value),
                status: Some(code),
                ..DataValue::null()
            });
        }
    }

    for (name, _) in METHODS {
        let method = id(&method_id(name));
        let outputs = id(&format!("{}.OutputArguments", method_id(name)));
        MethodBuilder::new(&method, QualifiedName::new(ns, name), name)
            .component_of(id("Cell"))
            .output_args(space, &outputs, &[("State", DataTypeId::String).into()])
            .executable(true)
            .user_executable(true)
            .insert(space);
    }
    let method = id(&method_id(LOAD_JOB));
    MethodBuilder::new(&method, QualifiedName::new(ns, LOAD_JOB), LOAD_JOB)
        .component_of(id("Cell"))
        .input_args(
            space,
            &id(&format!("{}.InputArguments", method_id(LOAD_JOB))),
            &[
                ("Program", DataTypeId::String).into(),
                ("PanelSerial", DataTypeId::String).into(),
            ],
        )
        .output_args(
            space,
            &id(&format!("{}.OutputArguments", method_id(LOAD_JOB))),
            &[("Job", DataTypeId::String).into()],
        )
        .executable(true)
        .user_executable(true)
        .insert(space);
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use control::{Counts, RobotView};

    #[test]
    fn every_variable_has_one_value_in_the_same_order() {
        let specs = variables();
        let vals = values(&Snapshot::new());
        assert_eq!(specs.len(), vals.len());
        for (spec, (id, value)) in specs.iter().zip(&vals) {
            assert_eq!(&spec.id, id);
            let expected = match value {
                Variant::Double(_) => DataTypeId::Double,
                Variant::Boolean(_) => DataTypeId::Boolean,
                Variant::String(_) => DataTypeId::String,
                Variant::UInt32(_) => DataTypeId::UInt32,
                // Not known yet (a safety state), or no estimate (the
                // remaining time with no job running): no value, a Bad
                // status.
                Variant::Empty => {
                    assert!(
                        id.starts_with("SafetyState1.") || id == "Cell.RemainingTime",
                        "{id} empty"
                    );
                    continue;
                }
                other => panic!("{id}: unexpected {other:?}"),
            };
            assert_eq!(spec.data_type, expected, "{id}");
        }
        let mut ids: Vec<&String> = specs.iter().map(|s| &s.id).collect();
        ids.sort();
        ids.dedup();
        assert_eq!(ids.len(), specs.len(), "node ids are unique");
    }

    #[test]
    fn snapshot_fields_land_on_their_variables() {
        let mut s = Snapshot::new();
        s.state = CellState::Held;
        s.counts = Counts {
            total: 24,
            done: 7,
            needs_inspection: 1,
            skipped: 2,
            scrapped: 0,
        };
        s.current_hole = Some("H08".into());
        s.program = "panel-a".into();
        s.program_loaded = true;
        s.protective_stop = true;
        let mut r1 = RobotView::new(1);
        r1.connected = true;
        r1.joints_deg = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0];
        r1.e1_mm = 1234.5;
        r1.speed_override = 0.2;
        r1.role = Some(control::RobotRole::Master);
        s.robots = vec![r1];
        let v: std::collections::HashMap<String, Variant> = values(&s).into_iter().collect();
        assert_eq!(v["Cell.State"], text("held"));
        assert_eq!(v["Cell.HolesDone"], Variant::UInt32(7));
        assert_eq!(v["Cell.HolesTotal"], Variant::UInt32(24));
        assert_eq!(v["Cell.HolesNeedingInspection"], Variant::UInt32(1));
        assert_eq!(v["Cell.CurrentHole"], text("H08"));
        assert_eq!(v["Cell.CurrentStep"], text(""));
        assert_eq!(v["Cell.Roles"], text("robot 1 master"));
        assert_eq!(v["Robot1.A3.ActualPosition"], Variant::Double(3.0));
        assert_eq!(v["Robot1.E1.ActualPosition"], Variant::Double(1234.5));
        assert_eq!(v["Robot1.SpeedOverride"], Variant::Double(20.0));
        assert_eq!(
            v["Robot1.InControl"],
            Variant::Boolean(false),
            "protective stop"
        );
        assert_eq!(v["Robot1.OnPath"], Variant::Boolean(true));
        assert_eq!(
            v["Robot2.InControl"],
            Variant::Boolean(false),
            "robot 2 absent"
        );
        assert!(matches!(v["Robot2.A1.ActualPosition"], Variant::Double(x) if x.is_nan()));
        assert_eq!(v["TaskControl1.TaskProgramName"], text("panel-a"));
        assert_eq!(v["TaskControl1.TaskProgramLoaded"], Variant::Boolean(true));
        assert_eq!(v["SafetyState1.ProtectiveStop"], Variant::Boolean(true));
    }

    #[test]
    fn unknown_safety_states_have_no_value_and_a_bad_status_never_a_guess() {
        let mut s = Snapshot::new();
        let v: std::collections::HashMap<String, Variant> = values(&s).into_iter().collect();
        for id in ["SafetyState1.OperationalMode", "SafetyState1.EmergencyStop"] {
            assert_eq!(v[id], Variant::Empty, "{id}");
            assert_eq!(status(&s, id, &v[id]), StatusCode::BadWaitingForInitialData);
        }
        assert_eq!(
            status(
                &s,
                "SafetyState1.ProtectiveStop",
                &v["SafetyState1.ProtectiveStop"]
            ),
            StatusCode::Good
        );
        s.emergency_stop = Some(true);
        s.set_mode(1, Some(control::OperatingMode::AutomaticExternal));
        s.set_mode(2, Some(control::OperatingMode::ManualReducedSpeed));
        let v: std::collections::HashMap<String, Variant> = values(&s).into_iter().collect();
        assert_eq!(v["SafetyState1.EmergencyStop"], Variant::Boolean(true));
        let mode = &v["SafetyState1.OperationalMode"];
        assert_eq!(
            *mode,
            text("robots differ: robot 1 AUTOMATIC_EXTERNAL, robot 2 MANUAL_REDUCED_SPEED")
        );
        assert_eq!(status(&s, MODE_ID, mode), StatusCode::Uncertain);
        s.set_mode(2, Some(control::OperatingMode::AutomaticExternal));
        let v: std::collections::HashMap<String, Variant> = values(&s).into_iter().collect();
        assert_eq!(v[MODE_ID], text("AUTOMATIC_EXTERNAL"));
        assert_eq!(status(&s, MODE_ID, &v[MODE_ID]), StatusCode::Good);
        assert_eq!(
            status(
                &s,
                "SafetyState1.EmergencyStop",
                &v["SafetyState1.EmergencyStop"]
            ),
            StatusCode::Good
        );
    }
}
