//! The simulated devices under the device layer, one binary: every device's
//! happy path, the sensor feed, every injected fault, and determinism and
//! robustness of the simulator.
#![allow(clippy::unwrap_used)]

use devices::{
    Backend, DeviceError, DeviceId, Devices, Direction, DrillParams, Fastener, ImageError, Layout,
    ProcessImage, RobotId, Signal, SignalKind, cell_layout, fault_code,
};
use devices_sim::{Fault, Noise, SimBus, SimConfig};
use proptest::prelude::*;

const R1: usize = 0;
const R2: usize = 1;

fn sim_devices(config: SimConfig, seed: u64) -> Devices<SimBus> {
    let layout = cell_layout().unwrap();
    let bus = SimBus::new(&layout, config, seed).unwrap();
    Devices::new(&layout, bus).unwrap()
}

#[test]
fn the_simulator_refuses_a_layout_missing_or_mistyping_a_signal() {
    let full = cell_layout().unwrap();
    let without: Vec<Signal> = full
        .signals()
        .iter()
        .filter(|s| s.name != "feeder.remaining")
        .cloned()
        .collect();
    let layout = Layout::new(full.input_bytes(), full.output_bytes(), without).unwrap();
    assert!(matches!(
        SimBus::new(&layout, SimConfig::instant(), 0),
        Err(DeviceError::Image(ImageError::UnknownSignal { ref name })) if name == "feeder.remaining"
    ));
    let retyped: Vec<Signal> = full
        .signals()
        .iter()
        .map(|s| {
            let mut s = s.clone();
            if s.name == "foot2.force_n" {
                s.kind = SignalKind::I32;
            }
            s
        })
        .collect();
    let layout = Layout::new(full.input_bytes(), full.output_bytes(), retyped).unwrap();
    assert!(matches!(
        SimBus::new(&layout, SimConfig::instant(), 0),
        Err(DeviceError::Image(ImageError::TypeMismatch { .. }))
    ));
}

// ------------------------------------------------------------- happy paths

#[test]
fn both_feet_clamp_to_1000_n_within_the_band_and_measure_the_stack() {
    let mut d = sim_devices(SimConfig::default(), 11);
    d.backend_mut().set_stack_mm(7.9);
    for r in [R1, R2] {
        d.foot[r].clamp(&mut d.image, 1000.0).unwrap();
    }
    // Not clamped before the first cycle.
    assert!(!d.foot[R1].clamped_within(&d.image, 950.0, 1050.0).unwrap());
    let cycles = d
        .cycle_until(500, "both clamped", |d| {
            Ok(d.foot[R1].clamped_within(&d.image, 950.0, 1050.0)?
                && d.foot[R2].clamped_within(&d.image, 950.0, 1050.0)?)
        })
        .unwrap();
    // A 0.15 s lag reaches 2 % in about 0.59 s: some 147 cycles of 4 ms.
    assert!((130..=160).contains(&cycles), "{cycles}");
    for r in [R1, R2] {
        let st = d.foot[r].status(&d.image).unwrap();
        assert!(st.clamped && !st.fault);
        assert!((st.force_n - 1000.0).abs() < 50.0, "{}", st.force_n);
        let stack = d.foot[r].stack_mm(&d.image).unwrap().unwrap();
        assert!((stack - 7.9).abs() < 0.05, "{stack}");
    }
    for r in [R1, R2] {
        d.foot[r].release(&mut d.image).unwrap();
    }
    d.cycle_until(500, "released", |d| {
        Ok(d.foot[R1].status(&d.image)?.force_n < 10.0)
    })
    .unwrap();
    assert!(!d.foot[R1].status(&d.image).unwrap().clamped);
    assert_eq!(d.foot[R1].stack_mm(&d.image).unwrap(), None);
}

#[test]
fn a_clamp_outside_the_band_is_a_typed_error() {
    let mut d = sim_devices(SimConfig::instant(), 3);
    d.foot[R1].clamp(&mut d.image, 1000.0).unwrap();
    d.cycle().unwrap();
    assert!(matches!(
        d.foot[R1].clamped_within(&d.image, 1200.0, 1300.0),
        Err(DeviceError::ClampOutOfBand {
            robot: RobotId::One,
            min_n: 1200.0,
            ..
        })
    ));
    assert!(matches!(
        d.foot[R1].clamped_within(&d.image, 1300.0, 1200.0),
        Err(DeviceError::InvalidArgument { .. })
    ));
}

#[test]
fn spindle_drills_to_depth_then_countersinks() {
    let mut d = sim_devices(SimConfig::default(), 5);
    let params = DrillParams {
        diameter_mm: 4.8,
        depth_mm: 6.35,
        feed_mm_min: 300.0,
    };
    d.spindle[R1].start_drill(&mut d.image, params).unwrap();
    // Until a cycle has run, the inputs still show the spindle idle: a
    // repeated start only rewrites the same outputs.
    d.spindle[R1].start_drill(&mut d.image, params).unwrap();
    d.cycle().unwrap();
    let st = d.spindle[R1].status(&d.image).unwrap();
    assert!(st.busy && !st.done && st.load_pct > 0.0);
    assert_eq!(
        d.spindle[R1].start_drill(&mut d.image, params).unwrap_err(),
        DeviceError::Busy {
            device: DeviceId::Spindle(RobotId::One)
        }
    );
    // 6.35 mm at 5 mm/s: 1.27 s, about 318 cycles.
    let cycles = d
        .cycle_until(1000, "drilled", |d| d.spindle[R1].is_done(&d.image))
        .unwrap();
    assert!((310..=325).contains(&cycles), "{cycles}");
    let st = d.spindle[R1].status(&d.image).unwrap();
    assert!(!st.busy && st.done);
    assert!((st.depth_mm - 6.35).abs() < 0.1, "{}", st.depth_mm);
    d.spindle[R1].finish(&mut d.image).unwrap();
    d.cycle().unwrap();
    assert!(!d.spindle[R1].status(&d.image).unwrap().done);

    d.spindle[R1].start_countersink(&mut d.image, 1.2).unwrap();
    d.cycle_until(1000, "countersunk", |d| d.spindle[R1].is_done(&d.image))
        .unwrap();
    let st = d.spindle[R1].status(&d.image).unwrap();
    assert!((st.csk_mm - 1.2).abs() < 0.1, "{}", st.csk_mm);
    assert!((st.depth_mm - 6.35).abs() < 0.1, "drilled depth is kept");
    // The other robot's spindle never moved.
    assert_eq!(d.spindle[R2].status(&d.image).unwrap().depth_mm, 0.0);
}

#[test]
fn drilling_follows_an_external_clock() {
    let mut d = sim_devices(SimConfig::default(), 5);
    let params = DrillParams {
        diameter_mm: 6.0,
        depth_mm: 10.0,
        feed_mm_min: 600.0,
    };
    d.backend_mut().set_time(0.0);
    d.spindle[R2].start_drill(&mut d.image, params).unwrap();
    d.cycle().unwrap();
    // Exchanges alone do not move an external clock.
    for _ in 0..100 {
        d.cycle().unwrap();
    }
    assert!(d.spindle[R2].status(&d.image).unwrap().depth_mm < 0.1);
    d.backend_mut().set_time(0.5);
    d.cycle().unwrap();
    let half = d.spindle[R2].status(&d.image).unwrap();
    assert!(half.busy && (half.depth_mm - 5.0).abs() < 0.1, "{half:?}");
    d.backend_mut().set_time(f64::NAN); // ignored
    d.backend_mut().set_time(0.2); // backwards: ignored
    d.backend_mut().set_time(1.0);
    d.cycle().unwrap();
    assert!(d.spindle[R2].is_done(&d.image).unwrap());
    assert_eq!(d.backend().time_s(), 1.0);
}

#[test]
fn feeder_feeds_and_counts_down() {
    let mut d = sim_devices(SimConfig::default(), 2);
    // Before the first cycle the inputs are all zero: the feeder looks empty.
    let fastener = Fastener {
        type_code: 3,
        length_mm: 12.7,
    };
    assert_eq!(
        d.feeder.request(&mut d.image, fastener).unwrap_err(),
        DeviceError::FeederEmpty
    );
    d.cycle().unwrap();
    let before = d.backend().fasteners_left();
    d.feeder.request(&mut d.image, fastener).unwrap();
    let cycles = d
        .cycle_until(1000, "fed", |d| d.feeder.is_fed(&d.image))
        .unwrap();
    assert!((70..=80).contains(&cycles), "{cycles}");
    let st = d.feeder.status(&d.image).unwrap();
    assert_eq!(st.remaining, before - 1);
    assert!(matches!(
        d.feeder.request(&mut d.image, fastener),
        Err(DeviceError::Busy { .. })
    ));
    d.feeder.finish(&mut d.image).unwrap();
    d.cycle().unwrap();
    assert!(!d.feeder.status(&d.image).unwrap().fed);
}

#[test]
fn both_emr_guns_fire_on_the_same_cycle_within_two_percent() {
    let mut d = sim_devices(SimConfig::default(), 9);
    d.cycle().unwrap();
    assert!(d.emr[R1].status(&d.image).unwrap().ready);
    d.fire_both([3000.0, 2500.0]).unwrap();
    d.cycle().unwrap();
    let e1 = d.emr[R1].delivered_j(&d.image).unwrap().unwrap();
    let e2 = d.emr[R2].delivered_j(&d.image).unwrap().unwrap();
    assert!((e1 / 3000.0 - 1.0).abs() <= 0.02, "{e1}");
    assert!((e2 / 2500.0 - 1.0).abs() <= 0.02, "{e2}");
    assert!(!d.emr[R1].status(&d.image).unwrap().ready);
    for r in [R1, R2] {
        d.emr[r].finish(&mut d.image).unwrap();
    }
    // 0.5 s recharge.
    let cycles = d
        .cycle_until(500, "recharged", |d| Ok(d.emr[R1].status(&d.image)?.ready))
        .unwrap();
    assert!((120..=130).contains(&cycles), "{cycles}");
    d.emr[R2].fire(&mut d.image, 1000.0).unwrap();
    d.cycle().unwrap();
    assert!(d.emr[R2].delivered_j(&d.image).unwrap().is_some());
}

#[test]
fn tool_change_takes_the_configured_cycles() {
    let config = SimConfig {
        tool_change_cycles: 40,
        ..SimConfig::default()
    };
    let mut d = sim_devices(config, 4);
    d.cycle().unwrap();
    assert_eq!(d.magazine.status(&d.image).unwrap().tool, 1);
    d.magazine.request(&mut d.image, 3).unwrap();
    let cycles = d
        .cycle_until(100, "tool 3", |d| d.magazine.is_done(&d.image))
        .unwrap();
    assert_eq!(cycles, 40);
    let st = d.magazine.status(&d.image).unwrap();
    assert_eq!((st.tool, st.busy, st.done), (3, false, true));
    d.magazine.finish(&mut d.image).unwrap();
    d.cycle().unwrap();
    assert!(!d.magazine.status(&d.image).unwrap().done);
    // The tool already mounted: done at once.
    d.magazine.request(&mut d.image, 3).unwrap();
    assert_eq!(
        d.cycle_until(5, "tool 3", |d| d.magazine.is_done(&d.image))
            .unwrap(),
        1
    );
}

#[test]
fn sensors_report_configured_values_with_noise() {
    let mut config = SimConfig::instant();
    config.hole_centre_mm[R2] = [0.4, -0.25];
    let mut d = sim_devices(config, 8);
    d.backend_mut()
        .set_laser_distances(
            RobotId::Two,
            [30.0, 30.5, 31.0, 29.5].map(Some),
            Noise::Added,
        )
        .unwrap();
    d.cycle().unwrap();
    let mm = d.lasers[R2].read(&d.image).unwrap();
    for (m, t) in mm.iter().zip([30.0, 30.5, 31.0, 29.5]) {
        assert!((m - t).abs() < 0.03, "{m} vs {t}");
    }
    assert_eq!(d.scanner[R2].readout(&d.image).unwrap(), None);
    d.scanner[R2].trigger(&mut d.image).unwrap();
    d.cycle().unwrap();
    let c = d.scanner[R2].readout(&d.image).unwrap().unwrap();
    assert!(
        (c.x_mm - 0.4).abs() < 0.05 && (c.y_mm + 0.25).abs() < 0.05,
        "{c:?}"
    );
    assert_eq!(c.seq, 1);
    d.scanner[R2].release(&mut d.image).unwrap();
    d.cycle().unwrap();
    assert_eq!(d.scanner[R2].readout(&d.image).unwrap(), None);
}

#[test]
fn sensors_report_what_the_caller_sets_with_or_without_noise() {
    let mut d = sim_devices(SimConfig::instant(), 21);
    let exact = [31.25, 30.5, 29.75, 30.125];
    let bus = d.backend_mut();
    bus.set_laser_distances(RobotId::One, exact.map(Some), Noise::Off)
        .unwrap();
    bus.set_laser_distances(RobotId::Two, exact.map(Some), Noise::Added)
        .unwrap();
    bus.set_scanner_reading(RobotId::One, Some([1.25, -0.5]), Noise::Off)
        .unwrap();
    d.cycle().unwrap();
    // Without noise: exactly the values set (all exact in f32), every cycle.
    for _ in 0..3 {
        assert_eq!(
            d.lasers[R1].read(&d.image).unwrap(),
            exact.map(|v| v as f32)
        );
        d.cycle().unwrap();
    }
    // With noise: near them, not on them.
    let noisy = d.lasers[R2].read(&d.image).unwrap();
    assert!(
        noisy
            .iter()
            .zip(exact)
            .all(|(m, t)| (f64::from(*m) - t).abs() < 0.03)
    );
    assert_ne!(noisy, exact.map(|v| v as f32));

    d.scanner[R1].trigger(&mut d.image).unwrap();
    d.cycle().unwrap();
    let c = d.scanner[R1].readout(&d.image).unwrap().unwrap();
    assert_eq!((c.x_mm, c.y_mm, c.seq), (1.25, -0.5, 1));
    d.scanner[R1].release(&mut d.image).unwrap();
    d.cycle().unwrap();

    // A sensor with no surface in range reads invalid; the others still read.
    d.backend_mut()
        .set_laser_distances(
            RobotId::One,
            [Some(30.0), None, Some(30.0), Some(30.0)],
            Noise::Off,
        )
        .unwrap();
    d.cycle().unwrap();
    assert_eq!(
        d.lasers[R1].status(&d.image).unwrap().valid,
        [true, false, true, true]
    );
    assert!(matches!(
        d.lasers[R1].read(&d.image),
        Err(DeviceError::BadReading { ref signal, .. }) if signal == "lasers1.d2_mm"
    ));

    // No hole in view: a triggered scanner never reports one, until a hole
    // is set; then its next measurement does.
    d.backend_mut()
        .set_scanner_reading(RobotId::One, None, Noise::Off)
        .unwrap();
    d.scanner[R1].trigger(&mut d.image).unwrap();
    for _ in 0..20 {
        d.cycle().unwrap();
        assert_eq!(d.scanner[R1].readout(&d.image).unwrap(), None);
    }
    d.backend_mut()
        .set_scanner_reading(RobotId::One, Some([-2.0, 0.75]), Noise::Off)
        .unwrap();
    d.cycle().unwrap();
    let c = d.scanner[R1].readout(&d.image).unwrap().unwrap();
    assert_eq!((c.x_mm, c.y_mm, c.seq), (-2.0, 0.75, 2));

    // Values that are not finite are refused and change nothing.
    let bus = d.backend_mut();
    assert!(matches!(
        bus.set_laser_distances(RobotId::Two, [Some(f64::NAN), None, None, None], Noise::Off),
        Err(DeviceError::InvalidConfig {
            what: "laser distance",
            ..
        })
    ));
    assert!(matches!(
        bus.set_scanner_reading(RobotId::One, Some([0.0, f64::INFINITY]), Noise::Off),
        Err(DeviceError::InvalidConfig {
            what: "hole centre",
            ..
        })
    ));
    d.cycle().unwrap();
    assert!(d.lasers[R2].read(&d.image).is_ok());
    assert_eq!(
        d.scanner[R1].readout(&d.image).unwrap().map(|c| c.x_mm),
        Some(-2.0)
    );
}

#[test]
fn a_full_hole_in_instant_mode_over_a_boxed_backend() {
    let layout = cell_layout().unwrap();
    let bus: Box<dyn Backend> = Box::new(SimBus::new(&layout, SimConfig::instant(), 1).unwrap());
    let mut d: Devices = Devices::new(&layout, bus).unwrap();
    for r in [R1, R2] {
        d.foot[r].clamp(&mut d.image, 1200.0).unwrap();
    }
    d.cycle_until(3, "clamp", |d| {
        Ok(d.foot[R1].clamped_within(&d.image, 1100.0, 1300.0)?
            && d.foot[R2].clamped_within(&d.image, 1100.0, 1300.0)?)
    })
    .unwrap();
    let params = DrillParams {
        diameter_mm: 4.1,
        depth_mm: 5.0,
        feed_mm_min: 200.0,
    };
    d.spindle[R1].start_drill(&mut d.image, params).unwrap();
    assert_eq!(
        d.cycle_until(3, "drill", |d| d.spindle[R1].is_done(&d.image))
            .unwrap(),
        1
    );
    d.spindle[R1].finish(&mut d.image).unwrap();
    d.cycle().unwrap();
    d.spindle[R1].start_countersink(&mut d.image, 1.0).unwrap();
    d.cycle_until(3, "csk", |d| d.spindle[R1].is_done(&d.image))
        .unwrap();
    d.spindle[R1].finish(&mut d.image).unwrap();
    d.feeder
        .request(
            &mut d.image,
            Fastener {
                type_code: 1,
                length_mm: 9.5,
            },
        )
        .unwrap();
    d.cycle_until(3, "fed", |d| d.feeder.is_fed(&d.image))
        .unwrap();
    d.feeder.finish(&mut d.image).unwrap();
    d.fire_both([2000.0, 2000.0]).unwrap();
    d.cycle_until(3, "fired", |d| {
        Ok(
            d.emr[R1].delivered_j(&d.image)?.is_some()
                && d.emr[R2].delivered_j(&d.image)?.is_some(),
        )
    })
    .unwrap();
    d.stop_all();
    d.cycle().unwrap();
    assert!(!d.foot[R1].status(&d.image).unwrap().clamped);
    assert_eq!(d.backend().name(), "sim");
    assert_eq!(d.cycles(), 7);
}

// ------------------------------------------------------------------- faults

#[test]
fn spindle_jam_is_a_fault_state_and_a_typed_error_until_acknowledged() {
    let mut d = sim_devices(SimConfig::default(), 6);
    let params = DrillParams {
        diameter_mm: 4.8,
        depth_mm: 6.0,
        feed_mm_min: 300.0,
    };
    d.spindle[R2].start_drill(&mut d.image, params).unwrap();
    for _ in 0..50 {
        d.cycle().unwrap();
    }
    d.backend_mut().inject(Fault::SpindleJam(RobotId::Two));
    d.cycle().unwrap();
    let st = d.spindle[R2].status(&d.image).unwrap();
    assert!(st.fault && !st.busy && !st.done);
    assert_eq!(st.fault_code, fault_code::SPINDLE_JAM);
    assert!(st.load_pct > 100.0);
    assert_eq!(
        d.spindle[R2].is_done(&d.image).unwrap_err(),
        DeviceError::SpindleJam {
            robot: RobotId::Two
        }
    );
    assert_eq!(
        d.spindle[R2].start_drill(&mut d.image, params).unwrap_err(),
        DeviceError::SpindleJam {
            robot: RobotId::Two
        }
    );
    // Robot 1's spindle is unaffected.
    assert!(d.spindle[R1].check(&d.image).is_ok());
    d.spindle[R2].acknowledge_fault(&mut d.image).unwrap();
    d.cycle().unwrap();
    assert!(!d.spindle[R2].status(&d.image).unwrap().fault);
    d.spindle[R2].start_drill(&mut d.image, params).unwrap();
    d.cycle_until(1000, "drilled", |d| d.spindle[R2].is_done(&d.image))
        .unwrap();
}

#[test]
fn feeder_empty_is_a_fault_state_and_a_typed_error_until_refilled() {
    let mut d = sim_devices(SimConfig::instant(), 6);
    d.backend_mut().inject(Fault::FeederEmpty);
    d.cycle().unwrap();
    let st = d.feeder.status(&d.image).unwrap();
    assert!(st.fault);
    assert_eq!((st.fault_code, st.remaining), (fault_code::FEEDER_EMPTY, 0));
    let fastener = Fastener {
        type_code: 2,
        length_mm: 10.0,
    };
    assert_eq!(
        d.feeder.request(&mut d.image, fastener).unwrap_err(),
        DeviceError::FeederEmpty
    );
    assert_eq!(
        d.feeder.is_fed(&d.image).unwrap_err(),
        DeviceError::FeederEmpty
    );
    d.backend_mut().refill(1);
    d.cycle().unwrap();
    d.feeder.request(&mut d.image, fastener).unwrap();
    d.cycle_until(3, "fed", |d| d.feeder.is_fed(&d.image))
        .unwrap();
    d.feeder.finish(&mut d.image).unwrap();
    d.cycle().unwrap();
    // The last one went: the count ends the run, not a fault.
    assert_eq!(d.feeder.status(&d.image).unwrap().remaining, 0);
    assert_eq!(
        d.feeder.request(&mut d.image, fastener).unwrap_err(),
        DeviceError::FeederEmpty
    );
}

#[test]
fn feeder_runs_dry_by_counting_down() {
    let config = SimConfig {
        feeder_count: 2,
        ..SimConfig::instant()
    };
    let mut d = sim_devices(config, 1);
    d.cycle().unwrap();
    let fastener = Fastener {
        type_code: 2,
        length_mm: 10.0,
    };
    for _ in 0..2 {
        d.feeder.request(&mut d.image, fastener).unwrap();
        d.cycle_until(3, "fed", |d| d.feeder.is_fed(&d.image))
            .unwrap();
        d.feeder.finish(&mut d.image).unwrap();
        d.cycle().unwrap();
    }
    // A controller bypassing the device check raises feed anyway: the
    // feeder latches the empty fault.
    d.image.set("feeder.type_code", 2_u16).unwrap();
    d.image.set("feeder.length_mm", 10.0_f32).unwrap();
    d.image.set("feeder.feed", true).unwrap();
    d.cycle().unwrap();
    assert_eq!(
        d.feeder.check(&d.image).unwrap_err(),
        DeviceError::FeederEmpty
    );
}

#[test]
fn clamp_lost_is_a_fault_state_and_a_typed_error_until_acknowledged() {
    let mut d = sim_devices(SimConfig::instant(), 12);
    for r in [R1, R2] {
        d.foot[r].clamp(&mut d.image, 1000.0).unwrap();
    }
    d.cycle().unwrap();
    assert!(d.foot[R2].clamped_within(&d.image, 950.0, 1050.0).unwrap());
    d.backend_mut().inject(Fault::ClampLost(RobotId::Two));
    d.cycle().unwrap();
    let st = d.foot[R2].status(&d.image).unwrap();
    assert!(st.fault && !st.clamped);
    assert_eq!(st.fault_code, fault_code::CLAMP_LOST);
    assert_eq!(
        d.foot[R2]
            .clamped_within(&d.image, 950.0, 1050.0)
            .unwrap_err(),
        DeviceError::ClampLost {
            robot: RobotId::Two
        }
    );
    assert_eq!(
        d.foot[R2].clamp(&mut d.image, 1000.0).unwrap_err(),
        DeviceError::ClampLost {
            robot: RobotId::Two
        }
    );
    assert!(d.foot[R1].clamped_within(&d.image, 950.0, 1050.0).unwrap());
    d.foot[R2].acknowledge_fault(&mut d.image).unwrap();
    d.cycle().unwrap();
    d.foot[R2].clamp(&mut d.image, 1000.0).unwrap();
    d.cycle().unwrap();
    assert!(d.foot[R2].clamped_within(&d.image, 950.0, 1050.0).unwrap());
}

#[test]
fn the_e_stop_and_the_guard_open_the_safety_circuit_until_cleared_or_released() {
    let mut d = sim_devices(SimConfig::instant(), 17);
    d.cycle().unwrap();
    assert!(
        d.safety.status(&d.image).unwrap().is_closed(),
        "closed at start"
    );
    d.backend_mut().inject(Fault::EmergencyStop);
    d.cycle().unwrap();
    let st = d.safety.status(&d.image).unwrap();
    assert!(st.emergency_stop && !st.guard_open, "{st:?}");
    d.backend_mut().inject(Fault::GuardOpen);
    d.backend_mut().clear(Fault::EmergencyStop);
    d.cycle().unwrap();
    let st = d.safety.status(&d.image).unwrap();
    assert!(!st.emergency_stop && st.guard_open, "{st:?}");
    d.backend_mut().clear(Fault::GuardOpen);
    d.cycle().unwrap();
    assert_eq!(d.safety.check(&d.image), Ok(()));
    // The panel reaches the bus after the controller took it over.
    let panel = d.backend().safety_panel();
    let mut moved = d;
    panel.set_emergency_stop(true);
    let r = moved.cycle_while_safe(10, "anything", |_| Ok(true));
    assert!(
        matches!(
            r,
            Err(DeviceError::SafetyStop {
                emergency_stop: true,
                guard_open: false
            })
        ),
        "{r:?}"
    );
    panel.set_emergency_stop(false);
    assert_eq!(moved.cycle_while_safe(10, "anything", |_| Ok(true)), Ok(1));
}

#[test]
fn emr_not_ready_is_a_fault_state_and_a_typed_error_until_cleared() {
    let mut d = sim_devices(SimConfig::instant(), 13);
    d.backend_mut().inject(Fault::EmrNotReady(RobotId::One));
    d.cycle().unwrap();
    let st = d.emr[R1].status(&d.image).unwrap();
    assert!(!st.ready && st.fault);
    assert_eq!(st.fault_code, fault_code::EMR_NOT_READY);
    assert_eq!(
        d.emr[R1].fire(&mut d.image, 2000.0).unwrap_err(),
        DeviceError::EmrNotReady {
            robot: RobotId::One
        }
    );
    // Both or neither: robot 2's gun is not armed either.
    assert_eq!(
        d.fire_both([2000.0, 2000.0]).unwrap_err(),
        DeviceError::EmrNotReady {
            robot: RobotId::One
        }
    );
    assert!(!d.image.get::<bool>("emr2.fire").unwrap());
    // A fire command forced onto the bus does nothing.
    d.image.set("emr1.energy_set_j", 2000.0_f32).unwrap();
    d.image.set("emr1.fire", true).unwrap();
    d.cycle().unwrap();
    assert!(!d.emr[R1].status(&d.image).unwrap().fired);
    d.emr[R1].finish(&mut d.image).unwrap();
    d.backend_mut().clear(Fault::EmrNotReady(RobotId::One));
    d.cycle().unwrap();
    assert!(d.emr[R1].status(&d.image).unwrap().ready);
    d.fire_both([2000.0, 2000.0]).unwrap();
    d.cycle().unwrap();
    assert!(d.emr[R1].delivered_j(&d.image).unwrap().is_some());
}

#[test]
fn blocked_laser_is_a_bad_reading_naming_the_sensor() {
    let mut d = sim_devices(SimConfig::instant(), 14);
    d.backend_mut().inject(Fault::LaserBlocked {
        robot: RobotId::One,
        sensor: 3,
    });
    d.backend_mut().inject(Fault::LaserBlocked {
        robot: RobotId::One,
        sensor: 9, // no such sensor: ignored
    });
    d.cycle().unwrap();
    assert!(!d.lasers[R1].status(&d.image).unwrap().valid[2]);
    assert!(matches!(
        d.lasers[R1].read(&d.image),
        Err(DeviceError::BadReading { ref signal, .. }) if signal == "lasers1.d3_mm"
    ));
    assert!(d.lasers[R2].read(&d.image).is_ok());
    d.backend_mut().clear(Fault::LaserBlocked {
        robot: RobotId::One,
        sensor: 3,
    });
    d.cycle().unwrap();
    assert!(d.lasers[R1].read(&d.image).is_ok());
}

#[test]
fn out_of_range_setpoints_are_refused_by_the_device_and_by_the_simulator() {
    let mut d = sim_devices(SimConfig::instant(), 15);
    for bad in [5000.0, 0.0, f32::NAN, f32::INFINITY] {
        assert!(matches!(
            d.foot[R1].clamp(&mut d.image, bad),
            Err(DeviceError::InvalidArgument {
                device: DeviceId::Foot(RobotId::One),
                ..
            })
        ));
    }
    assert!(matches!(
        d.magazine.request(&mut d.image, 0),
        Err(DeviceError::InvalidArgument { .. })
    ));
    assert!(matches!(
        d.emr[R2].fire(&mut d.image, -1.0),
        Err(DeviceError::InvalidArgument { .. })
    ));
    // Written behind the device's back, the simulator latches a PARAM fault.
    d.image.set("foot1.force_set_n", f32::NAN).unwrap();
    d.image.set("foot1.clamp", true).unwrap();
    d.cycle().unwrap();
    assert_eq!(
        d.foot[R1].check(&d.image).unwrap_err(),
        DeviceError::Fault {
            device: DeviceId::Foot(RobotId::One),
            code: fault_code::PARAM
        }
    );
    d.foot[R1].acknowledge_fault(&mut d.image).unwrap();
    d.cycle().unwrap();
    assert!(d.foot[R1].check(&d.image).is_ok());
    // A tool the magazine does not hold.
    d.magazine.request(&mut d.image, 99).unwrap();
    d.cycle().unwrap();
    assert_eq!(
        d.magazine.is_done(&d.image).unwrap_err(),
        DeviceError::Fault {
            device: DeviceId::Magazine,
            code: fault_code::BAD_TOOL
        }
    );
}

#[test]
fn simulator_refuses_bad_configs_and_wrong_area_sizes() {
    let layout = cell_layout().unwrap();
    let bad = SimConfig {
        clamp_tau_s: f64::NAN,
        ..SimConfig::default()
    };
    assert!(matches!(
        SimBus::new(&layout, bad, 0),
        Err(DeviceError::InvalidConfig {
            what: "clamp_tau_s",
            ..
        })
    ));
    let mut bus = SimBus::new(&layout, SimConfig::default(), 0).unwrap();
    let mut inputs = vec![0u8; layout.input_bytes()];
    assert_eq!(
        bus.exchange(&[0u8; 3], &mut inputs).unwrap_err(),
        DeviceError::AreaSize {
            backend: "sim".into(),
            direction: Direction::Output,
            expected: layout.output_bytes(),
            actual: 3
        }
    );
    assert!(matches!(
        bus.exchange(&vec![0u8; layout.output_bytes()], &mut [0u8; 1]),
        Err(DeviceError::AreaSize {
            direction: Direction::Input,
            ..
        })
    ));
}

// ------------------------------------------------------ determinism, robustness

/// Runs a fixed script and returns every input area seen.
fn scripted_run(seed: u64) -> Vec<Vec<u8>> {
    let mut d = sim_devices(SimConfig::default(), seed);
    let mut seen = Vec::new();
    d.foot[R1].clamp(&mut d.image, 900.0).unwrap();
    d.spindle[R1]
        .start_drill(
            &mut d.image,
            DrillParams {
                diameter_mm: 5.0,
                depth_mm: 2.0,
                feed_mm_min: 600.0,
            },
        )
        .unwrap();
    d.scanner[R2].trigger(&mut d.image).unwrap();
    for n in 0..300 {
        if n == 100 {
            d.fire_both([1500.0, 1500.0]).unwrap();
        }
        d.cycle().unwrap();
        seen.push(d.image.inputs().to_vec());
    }
    seen
}

#[test]
fn same_seed_same_inputs_other_seed_other_noise() {
    assert_eq!(scripted_run(77), scripted_run(77));
    assert_ne!(scripted_run(77), scripted_run(78));
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn arbitrary_output_bytes_never_panic_the_simulator(
        frames in proptest::collection::vec(proptest::collection::vec(any::<u8>(), 92), 1..40),
        times in proptest::collection::vec(any::<f64>(), 0..5),
        faults in proptest::collection::vec(0u8..6, 0..4),
        instant in any::<bool>(),
    ) {
        let layout = cell_layout().unwrap();
        let config = SimConfig { instant, tool_change_cycles: 3, ..SimConfig::default() };
        let mut bus = SimBus::new(&layout, config, 1).unwrap();
        for f in faults {
            bus.inject(match f {
                0 => Fault::SpindleJam(RobotId::One),
                1 => Fault::FeederEmpty,
                2 => Fault::ClampLost(RobotId::Two),
                3 => Fault::EmrNotReady(RobotId::Two),
                4 => Fault::LaserBlocked { robot: RobotId::One, sensor: 0 },
                _ => Fault::LaserBlocked { robot: RobotId::Two, sensor: 4 },
            });
        }
        for t in times {
            bus.set_time(t);
        }
        let mut inputs = vec![0u8; layout.input_bytes()];
        let mut img = ProcessImage::new(&layout);
        for frame in &frames {
            bus.exchange(frame, &mut inputs).unwrap();
            img.inputs_mut().copy_from_slice(&inputs);
            // Every input decodes, and the devices' reads return (Ok or Err).
            for s in layout.signals() {
                img.value(&s.name).unwrap();
            }
        }
        let mut d = Devices::new(&layout, bus).unwrap();
        d.image.outputs_mut().copy_from_slice(frames.last().unwrap());
        d.cycle().unwrap();
        for r in [R1, R2] {
            let _ = d.foot[r].clamped_within(&d.image, 0.0, 2000.0);
            let _ = d.foot[r].stack_mm(&d.image);
            let _ = d.spindle[r].is_done(&d.image);
            let _ = d.lasers[r].read(&d.image);
            let _ = d.scanner[r].readout(&d.image);
            let _ = d.emr[r].delivered_j(&d.image);
        }
        let _ = d.magazine.is_done(&d.image);
        let _ = d.feeder.is_fed(&d.image);
    }

    #[test]
    fn arbitrary_area_lengths_are_errors_not_panics(out_len in 0usize..200, in_len in 0usize..200) {
        let layout = cell_layout().unwrap();
        let mut bus = SimBus::new(&layout, SimConfig::default(), 2).unwrap();
        let mut inputs = vec![0u8; in_len];
        let r = bus.exchange(&vec![0xFF; out_len], &mut inputs);
        prop_assert_eq!(r.is_ok(), out_len == 92 && in_len == 156);
    }
}
