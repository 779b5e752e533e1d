//! `cargo bench -p devices-ethercat --bench ethercat`: the EtherCAT
//! backend's cyclic task at a 1 ms cycle against the simulated segment (a
//! coupler and three modules carrying the whole cell layout), with the
//! application exchanging the image as fast as the bus allows.
//!
//! Prints, over a bounded number of bus cycles (10 000 = 10 s by default,
//! `ETHERCAT_BENCH_CYCLES` to change it): the deviation of each cycle's
//! period from 1 ms, how late each cycle woke after its deadline, the
//! process-data round trip (ethercrab's `tx_rx` through the simulated wire)
//! and the latency of one `exchange` call; p50, p99 and max of each. The
//! bus thread runs at normal priority on a shared machine: these are the
//! figures without real-time tuning (see ETHERCAT.md).

#![allow(clippy::unwrap_used)] // a benchmark harness: a failure should stop it loudly

use std::time::{Duration, Instant};

use devices::{
    Backend, EmrGun, FastenerFeeder, LaserSensors, Layout, LineScanner, PressureFoot,
    SafetyCircuit, Spindle, ToolMagazine, cell_layout,
};
use devices_ethercat::sim::{SimSegment, SimSubDevice};
use devices_ethercat::{EthercatBackend, EthercatConfig, PdiRange, SubDeviceMap, TimingSummary};

const VENDOR: u32 = 0x0000_0E5A;

/// Ranges for a module carrying the given device blocks, each named by the
/// first signal of its output block and of its input block.
fn module(
    layout: &Layout,
    blocks: &[(Option<&str>, Option<&str>, usize, usize)],
) -> (Vec<PdiRange>, Vec<PdiRange>, u16, u16) {
    let at = |name: &str| layout.signal(name).unwrap().offset_bytes;
    let (mut outputs, mut inputs) = (Vec::new(), Vec::new());
    let (mut out_pdi, mut in_pdi) = (0usize, 0usize);
    for &(out_signal, in_signal, out_bytes, in_bytes) in blocks {
        if let Some(s) = out_signal {
            outputs.push(PdiRange {
                pdi_offset: out_pdi,
                image_offset: at(s),
                len: out_bytes,
            });
            out_pdi += out_bytes;
        }
        if let Some(s) = in_signal {
            inputs.push(PdiRange {
                pdi_offset: in_pdi,
                image_offset: at(s),
                len: in_bytes,
            });
            in_pdi += in_bytes;
        }
    }
    (outputs, inputs, out_pdi as u16, in_pdi as u16)
}

fn us(d: Duration) -> f64 {
    d.as_secs_f64() * 1e6
}

fn row(what: &str, s: TimingSummary) {
    println!(
        "  {what:<28} {:>8} {:>10.0} {:>10.0} {:>10.0}",
        s.samples,
        us(s.p50),
        us(s.p99),
        us(s.max)
    );
}

fn main() {
    let cycles: u64 = std::env::var("ETHERCAT_BENCH_CYCLES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(10_000);
    let layout = cell_layout().unwrap();

    let mut sims = vec![SimSubDevice::new("TANDEM-CPL", VENDOR, 0x10, 0, 0)];
    let mut maps = vec![SubDeviceMap::new(0, "TANDEM-CPL", VENDOR, 0x10)];
    for r in 1..=2u16 {
        let names = [
            format!("foot{r}.clamp"),
            format!("foot{r}.clamped"),
            format!("spindle{r}.drill"),
            format!("spindle{r}.busy"),
            format!("lasers{r}.valid1"),
            format!("scanner{r}.trigger"),
            format!("scanner{r}.valid"),
            format!("emr{r}.fire"),
            format!("emr{r}.ready"),
        ];
        let blocks = [
            (
                Some(names[0].as_str()),
                Some(names[1].as_str()),
                PressureFoot::OUT_BYTES,
                PressureFoot::IN_BYTES,
            ),
            (
                Some(names[2].as_str()),
                Some(names[3].as_str()),
                Spindle::OUT_BYTES,
                Spindle::IN_BYTES,
            ),
            (None, Some(names[4].as_str()), 0, LaserSensors::IN_BYTES),
            (
                Some(names[5].as_str()),
                Some(names[6].as_str()),
                LineScanner::OUT_BYTES,
                LineScanner::IN_BYTES,
            ),
            (
                Some(names[7].as_str()),
                Some(names[8].as_str()),
                EmrGun::OUT_BYTES,
                EmrGun::IN_BYTES,
            ),
        ];
        let (outputs, inputs, out_bytes, in_bytes) = module(&layout, &blocks);
        let name = format!("TANDEM-EE{r}");
        sims.push(SimSubDevice::new(
            &name,
            VENDOR,
            0x40 + u32::from(r),
            out_bytes,
            in_bytes,
        ));
        maps.push(SubDeviceMap {
            outputs,
            inputs,
            ..SubDeviceMap::new(r, &name, VENDOR, 0x40 + u32::from(r))
        });
    }
    let (outputs, inputs, out_bytes, in_bytes) = module(
        &layout,
        &[
            (
                Some("magazine.change"),
                Some("magazine.busy"),
                ToolMagazine::OUT_BYTES,
                ToolMagazine::IN_BYTES,
            ),
            (
                Some("feeder.feed"),
                Some("feeder.fed"),
                FastenerFeeder::OUT_BYTES,
                FastenerFeeder::IN_BYTES,
            ),
            (None, Some("safety.estop_ok"), 0, SafetyCircuit::IN_BYTES),
        ],
    );
    sims.push(SimSubDevice::new(
        "TANDEM-CELL",
        VENDOR,
        0x50,
        out_bytes,
        in_bytes,
    ));
    maps.push(SubDeviceMap {
        outputs,
        inputs,
        ..SubDeviceMap::new(3, "TANDEM-CELL", VENDOR, 0x50)
    });

    let segment = SimSegment::new(sims).unwrap();
    let config = EthercatConfig {
        cycle: Duration::from_millis(1),
        // Count a late cycle rather than stop the run on it.
        stale_cycles: 1000,
        subdevices: maps,
        ..EthercatConfig::new("sim-bench")
    };
    let t0 = Instant::now();
    let mut bus = EthercatBackend::simulated(&layout, config, segment).unwrap();
    let bring_up = t0.elapsed();

    let mut outputs = vec![0u8; layout.output_bytes()];
    let mut inputs = vec![0u8; layout.input_bytes()];
    // Warm up, then measure from a clean slate.
    for _ in 0..200 {
        bus.exchange(&outputs, &mut inputs).unwrap();
    }
    bus.reset_timing();
    let start_cycles = bus.stats().cycles;
    let start_faults = bus.stats().faulty_cycles;
    let start_overruns = bus.stats().overruns;
    let limit = Duration::from_millis(cycles).saturating_mul(3) + Duration::from_secs(5);
    let started = Instant::now();
    let mut latency = Vec::with_capacity(cycles as usize);
    let mut errors = 0u64;
    while bus.stats().cycles - start_cycles < cycles && started.elapsed() < limit {
        outputs[0] ^= 1;
        let t = Instant::now();
        if bus.exchange(&outputs, &mut inputs).is_err() {
            errors += 1;
        }
        latency.push(t.elapsed());
    }
    let elapsed = started.elapsed();
    let timing = bus.timing();
    let stats = bus.stats();
    latency.sort();
    let n = latency.len().max(1);
    let q = |p: f64| latency[((p * n as f64).ceil() as usize).clamp(1, n) - 1];
    let exchange = TimingSummary {
        samples: latency.len() as u64,
        p50: q(0.5),
        p99: q(0.99),
        max: latency.last().copied().unwrap_or_default(),
    };

    println!(
        "EtherCAT backend, simulated segment of {} subdevices ({} output bytes, {} input bytes \
         of the cell layout), 1 ms cycle",
        bus.subdevices().len(),
        layout.output_bytes(),
        layout.input_bytes()
    );
    println!(
        "  bring-up to OP: {:.1} ms; measured {} cycles in {:.2} s; overruns {}, faulty cycles {}, \
         failed exchanges {}",
        bring_up.as_secs_f64() * 1e3,
        stats.cycles - start_cycles,
        elapsed.as_secs_f64(),
        stats.overruns - start_overruns,
        stats.faulty_cycles - start_faults,
        errors
    );
    println!(
        "  {:<28} {:>8} {:>10} {:>10} {:>10}",
        "figure (µs)", "samples", "p50", "p99", "max"
    );
    row("cycle period deviation", timing.period_deviation);
    row("wake-up latency", timing.wake_latency);
    row("tx_rx round trip", timing.round_trip);
    row("exchange() call", exchange);
}
