//! `rcs bench record`: a 1 kHz servo level on the real-time executor alone, then the
//! same while recording a 256x256 gray image and 20 small channels every cycle through
//! the recorder (issue 7: recording must not raise the servo's late-start p99 by more
//! than 20%). Also the machine sampler (`/proc/stat`) of `rcs bench core --soak-s`.

use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use rcs_core::blackboard::Writer;
use rcs_core::diag::{Histogram, LevelDiag};
use rcs_core::probe::{ProbeReport, mono_ns};
use rcs_core::{
    Context, HierarchyConfig, Level, NodeConfig, NodeDecl, NodeError, Ports, RealTimeExecutor,
    Registry, SensoryProcessing,
};
use rcs_log::observe::{Encoders, HierarchyRecorder, RecordOptions};
use rcs_log::schema::encode_image_parts;
use rcs_log::{ChannelKind, Compression, ImageEncoding, PixelFormat, RecorderConfig, WhenFull};
use serde_json::{Value, json};

use crate::bench::{Args, RtOptions, levels, load_average};

const W: u32 = 256;
const H: u32 = 256;
const SMALL: usize = 20;

/// One `/proc/stat` sample: per CPU (index 0: all CPUs, then cpu0, cpu1, ...), steal
/// and idle time in clock ticks, and the number of runnable tasks.
struct StatSample {
    mono_ns: u64,
    steal: Vec<u64>,
    idle: Vec<u64>,
    total: Vec<u64>,
    procs_running: u64,
}

fn read_stat(buf: &mut String) -> Option<StatSample> {
    use std::io::Read;
    buf.clear();
    std::fs::File::open("/proc/stat")
        .ok()?
        .read_to_string(buf)
        .ok()?;
    let mono = mono_ns();
    let (mut steal, mut idle, mut total) = (Vec::new(), Vec::new(), Vec::new());
    let mut procs_running = 0;
    for line in buf.lines() {
        let mut f = line.split_whitespace();
        let Some(name) = f.next() else { continue };
        if name.starts_with("cpu") {
            // user nice system idle iowait irq softirq steal guest guest_nice
            let v: Vec<u64> = f.filter_map(|x| x.parse().ok()).collect();
            if v.len() >= 8 {
                idle.push(v[3] + v[4]);
                steal.push(v[7]);
                total.push(v[..8].iter().sum());
            }
        } else if name == "procs_running" {
            procs_running = f.next().and_then(|x| x.parse().ok()).unwrap_or(0);
        }
    }
    Some(StatSample {
        mono_ns: mono,
        steal,
        idle,
        total,
        procs_running,
    })
}

/// Samples `/proc/stat` on a normal-priority thread until finished.
pub(crate) struct StatSampler {
    stop: Arc<AtomicBool>,
    handle: Option<JoinHandle<Vec<StatSample>>>,
}

impl StatSampler {
    /// Starts sampling every `every`.
    pub(crate) fn start(every: Duration) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let s = Arc::clone(&stop);
        let handle = std::thread::Builder::new()
            .name("bench-stat".into())
            .spawn(move || {
                let mut buf = String::with_capacity(1 << 14);
                let mut out = Vec::new();
                while !s.load(Ordering::Relaxed) {
                    if let Some(x) = read_stat(&mut buf) {
                        out.push(x);
                    }
                    std::thread::sleep(every);
                }
                out.extend(read_stat(&mut buf));
                out
            })
            .ok();
        StatSampler { stop, handle }
    }

    /// Stops and returns the samples.
    pub(crate) fn finish(mut self) -> Samples {
        self.stop.store(true, Ordering::Relaxed);
        Samples(
            self.handle
                .take()
                .and_then(|h| h.join().ok())
                .unwrap_or_default(),
        )
    }
}

/// `/proc/stat` samples of a run.
pub(crate) struct Samples(Vec<StatSample>);

/// ms per clock tick of `/proc/stat` (USER_HZ is 100 on Linux).
const TICK_MS: f64 = 10.0;

impl Samples {
    /// The samples bracketing `[a, b]` (`mono_ns`): the last at or before `a` and the
    /// first at or after `b`.
    fn bracket(&self, a: u64, b: u64) -> Option<(&StatSample, &StatSample)> {
        let first = self.0.iter().rev().find(|s| s.mono_ns <= a)?;
        let last = self.0.iter().find(|s| s.mono_ns >= b)?;
        Some((first, last))
    }

    /// Steal time on `cpu` (None: all CPUs) between the samples bracketing `[a, b]`, ms,
    /// with the length of that bracket in ms.
    fn steal_ms(&self, cpu: Option<usize>, a: u64, b: u64) -> Option<(f64, f64)> {
        let (s0, s1) = self.bracket(a, b)?;
        let i = cpu.map_or(0, |c| c + 1);
        let d = s1.steal.get(i)?.checked_sub(*s0.steal.get(i)?)?;
        Some((d as f64 * TICK_MS, (s1.mono_ns - s0.mono_ns) as f64 * 1e-6))
    }

    fn procs_running_max(&self, a: u64, b: u64) -> Option<u64> {
        self.0
            .iter()
            .filter(|s| s.mono_ns >= a && s.mono_ns <= b)
            .map(|s| s.procs_running)
            .max()
    }

    /// Whole-run figures per CPU: steal ms and per second, idle share.
    pub(crate) fn summary(&self) -> Value {
        let (Some(a), Some(b)) = (self.0.first(), self.0.last()) else {
            return Value::Null;
        };
        let secs = (b.mono_ns - a.mono_ns) as f64 * 1e-9;
        let per_cpu = |f: &dyn Fn(usize) -> f64| -> Vec<f64> {
            (0..a.steal.len().min(b.steal.len())).map(f).collect()
        };
        let steal = per_cpu(&|i| (b.steal[i] - a.steal[i]) as f64 * TICK_MS);
        let idle = per_cpu(&|i| {
            let t = (b.total[i] - a.total[i]) as f64;
            if t > 0.0 {
                (b.idle[i] - a.idle[i]) as f64 / t
            } else {
                0.0
            }
        });
        let mut running: Vec<u64> = self.0.iter().map(|s| s.procs_running).collect();
        running.sort_unstable();
        json!({
            "samples": self.0.len(),
            "seconds": secs,
            "cpus": "index 0: all CPUs, then cpu0, cpu1, ...",
            "steal_ms": steal,
            "steal_ms_per_s": steal.iter().map(|s| s / secs.max(1e-9)).collect::<Vec<_>>(),
            "idle_share": idle,
            "procs_running_p50": running.get(running.len() / 2),
            "procs_running_max": running.last(),
            "note": "/proc/stat counts in 10 ms ticks: steal over a window shorter than ~20 ms is coarse",
        })
    }
}

/// The probe report as JSON, each overrun record with the steal time of the servo's CPU
/// and the most runnable tasks in the 20 ms either side, plus a count per cause.
pub(crate) fn probe_json(p: Option<&ProbeReport>, samples: &Samples, cpu: Option<usize>) -> Value {
    let Some(p) = p else { return Value::Null };
    let Ok(mut v) = serde_json::to_value(p) else {
        return Value::Null;
    };
    let margin = 20_000_000;
    let mut causes = serde_json::Map::new();
    if let Some(recs) = v["records"].as_array_mut() {
        for (j, r) in recs.iter_mut().zip(&p.records) {
            let end = r.mono_ns + ((r.late_us + r.exec_us) * 1e3) as u64;
            let (a, b) = (r.mono_ns.saturating_sub(margin), end + margin);
            if let Some((steal, window)) = samples.steal_ms(cpu, a, b) {
                j["servo_cpu_steal_ms"] = json!(steal);
                j["steal_window_ms"] = json!(window);
            }
            j["procs_running_max"] = json!(samples.procs_running_max(a, b));
            let n = causes.entry(r.cause).or_insert(json!(0));
            *n = json!(n.as_u64().unwrap_or(0) + 1);
        }
    }
    v["causes"] = Value::Object(causes);
    v
}

/// A gray camera frame.
struct Frame {
    width: u32,
    height: u32,
    data: Vec<u8>,
}

fn encode_frame(f: &Frame, t: u64, images: ImageEncoding, out: &mut Vec<u8>) -> Result<(), String> {
    encode_image_parts(
        f.width,
        f.height,
        PixelFormat::Mono8,
        "camera",
        &f.data,
        t,
        images,
        out,
    )
}

/// Writes one of 16 prepared textures into its entry each cycle (in place when the
/// entry has a free buffer, as a camera driver would).
struct Camera {
    frames: Arc<Vec<Vec<u8>>>,
    out: Option<Writer<Frame>>,
}

impl SensoryProcessing for Camera {
    fn configure(&mut self, ports: &mut Ports<'_>) -> Result<(), NodeError> {
        self.out = Some(ports.writer("image")?);
        Ok(())
    }
    fn cycle(&mut self, ctx: &mut Context<'_>) -> Result<(), NodeError> {
        let src = &self.frames[ctx.cycle() as usize % self.frames.len()];
        let out = self
            .out
            .as_mut()
            .ok_or_else(|| NodeError::new("not configured"))?;
        out.write_reusing(
            ctx.now(),
            || Frame {
                width: W,
                height: H,
                data: vec![0; src.len()],
            },
            |f| f.data.copy_from_slice(src),
        );
        Ok(())
    }
}

fn textures() -> Arc<Vec<Vec<u8>>> {
    let mut s = 0x1234_5678_9abc_def0u64;
    Arc::new(
        (0..16u32)
            .map(|i| {
                (0..W * H)
                    .map(|k| {
                        s = s
                            .wrapping_mul(6364136223846793005)
                            .wrapping_add(1442695040888963407);
                        let (x, y) = (k % W, k / W);
                        let base = u64::from((x + 2 * i) ^ (y / 2)) & 0xff;
                        (base / 2 + ((s >> 60) & 7) + 60) as u8
                    })
                    .collect()
            })
            .collect(),
    )
}

fn servo_hierarchy(spin: Duration, rt: RtOptions) -> anyhow::Result<rcs_core::Hierarchy> {
    let mut r = Registry::with_builtins();
    let frames = textures();
    r.register("bench_camera", move |_p| {
        Ok(NodeDecl::sp(Camera {
            frames: Arc::clone(&frames),
            out: None,
        })
        .writes::<Frame>("image"))
    })?;
    let mut cfg = levels(HierarchyConfig::new("record_bench"), spin, false, rt)
        .node(NodeConfig::kind("camera", "bench_camera", Level::Servo).wire("image", "camera"));
    for k in 0..SMALL {
        cfg = cfg.node(
            NodeConfig::kind(&format!("axis{k}"), "counter", Level::Servo)
                .wire("out", &format!("axis{k}")),
        );
    }
    Ok(cfg.build(&r)?)
}

fn servo_json(l: &LevelDiag) -> Value {
    json!({
        "cycles": l.cycles,
        "overruns": l.overruns,
        "late_us": l.late_start_us,
        "exec_us": l.exec_us,
    })
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

/// Runs `ex` for `secs` with the servo probed (at most 64 overrun records) and
/// `/proc/stat` sampled every 5 ms: the report and the probe's JSON (causes of overruns).
fn probed_run(
    ex: &mut RealTimeExecutor,
    secs: f64,
    servo_cpu: Option<usize>,
) -> anyhow::Result<(rcs_core::RunReport, Value)> {
    ex.probe(Level::Servo, 64);
    let sampler = StatSampler::start(Duration::from_millis(5));
    let r = ex.run_for(Duration::from_secs_f64(secs))?;
    let samples = sampler.finish();
    let probe = probe_json(r.probes.first(), &samples, servo_cpu);
    Ok((r, probe))
}

/// What every run of `rcs bench record` shares: the options, the encoders, the log's
/// place and the recorder's configuration.
struct Setup {
    rt: RtOptions,
    spin: Duration,
    secs: f64,
    dir: std::path::PathBuf,
    enc: Encoders,
    options: RecordOptions,
    config: RecorderConfig,
    servo_cpu: Option<usize>,
}

impl Setup {
    fn of(args: &Args) -> anyhow::Result<Self> {
        let rt = RtOptions::of(args);
        let compression: Compression = args
            .compression
            .parse()
            .map_err(|e| anyhow::anyhow!("--compression: {e}"))?;
        let mut enc = Encoders::with_builtins();
        enc.custom::<Frame>(ChannelKind::RawImage, encode_frame);
        let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
        Ok(Setup {
            rt,
            spin: Duration::from_nanos((args.spin_us.max(0.0) * 1e3) as u64),
            secs: if args.quick { 0.3 } else { args.record_s },
            dir: args.record_dir.clone().unwrap_or_else(std::env::temp_dir),
            enc,
            options: RecordOptions {
                clock_mode: "real_time".into(),
                skip_links: true,
                ..RecordOptions::default()
            },
            config: RecorderConfig {
                compression,
                queue_capacity: 16384,
                when_full: WhenFull::Drop,
                // the writer off the servo's CPU (the servo is pinned to the last one)
                writer_cpu: (rt.pin && cpus > 1).then_some(0),
                ..RecorderConfig::default()
            },
            servo_cpu: rt.thread(0).cpu,
        })
    }

    /// The log of round `round` (deleted after the run).
    fn log_path(&self, round: u32) -> std::path::PathBuf {
        self.dir.join(format!(
            "rcs_bench_record_{}_{round}.mcap",
            std::process::id()
        ))
    }
}

/// Bytes of camera images the recording wrote.
fn image_bytes(report: &rcs_log::RecordReport) -> u64 {
    report
        .channels
        .iter()
        .filter(|c| c.topic == "/camera")
        .map(|c| c.written * u64::from(W * H))
        .sum()
}

/// Runs `rcs bench record`.
pub(crate) fn run(args: &Args) -> anyhow::Result<ExitCode> {
    if args.paired {
        return run_paired(args);
    }
    let setup = Setup::of(args)?;
    let Setup {
        rt,
        spin,
        secs,
        servo_cpu,
        ..
    } = setup;
    let load_before = load_average();
    let (mut alone, mut recording) = (Vec::new(), Vec::new());
    let (mut p99_ratios, mut p50_ratios) = (Vec::new(), Vec::new());
    // every round's late starts pooled: one p99 per condition that a single round's
    // bad luck cannot flip
    let (mut pooled_a, mut pooled_b) = (Histogram::default(), Histogram::default());
    let mut realtime = Value::Null;
    for round in 0..args.rounds.max(1) {
        let mut ex = rt.executor(servo_hierarchy(spin, rt)?);
        let (a, probe_a) = probed_run(&mut ex, secs, servo_cpu)?;
        if let Some(s) = ex.hierarchy().level_stats(Level::Servo) {
            pooled_a.merge(&s.late_start_ns);
        }
        let la = a.diagnostics.levels[0].clone();
        realtime = json!({"servo": la.realtime, "memory_lock": a.memory_lock});

        let h = servo_hierarchy(spin, rt)?;
        let path = setup.log_path(round);
        let rec =
            HierarchyRecorder::start(&h, &path, setup.config.clone(), &setup.enc, &setup.options)?;
        let mut ex = rt.executor(h);
        let (b, probe_b) = probed_run(&mut ex, secs, servo_cpu)?;
        if let Some(s) = ex.hierarchy().level_stats(Level::Servo) {
            pooled_b.merge(&s.late_start_ns);
        }
        drop(ex);
        let report = rec.finish();
        let _ = std::fs::remove_file(&path);
        let report = report?;
        let lb = b.diagnostics.levels[0].clone();
        let image_bytes = image_bytes(&report);
        let mb_s = |bytes: u64| bytes as f64 / 1e6 / b.wall_time_s;
        p99_ratios.push(lb.late_start_us.p99 / la.late_start_us.p99);
        p50_ratios.push(lb.late_start_us.p50 / la.late_start_us.p50);
        let mut a_json = servo_json(&la);
        a_json["servo_probe"] = probe_a;
        a_json["deadline_phase_us"] = json!(a.deadline_phase_us);
        alone.push(a_json);
        recording.push(json!({
            "servo": servo_json(&lb),
            "servo_probe": probe_b,
            "deadline_phase_us": b.deadline_phase_us,
            "late_p99_ratio": lb.late_start_us.p99 / la.late_start_us.p99,
            "image_mb_s": mb_s(image_bytes),
            "encoded_mb_s": mb_s(report.message_bytes),
            "file_mb_s": mb_s(report.file_bytes),
            "written": report.total_written(),
            "dropped": report.total_dropped(),
            "writer_cpu_s": report.writer_cpu_seconds,
            "writer_pinned": report.writer_pinned,
        }));
    }
    let out = json!({
        "seconds_per_run": secs,
        "rounds": args.rounds.max(1),
        "compression": args.compression,
        "servo_spin_us": args.spin_us,
        "image": format!("{W}x{H} mono8 every 1 ms"),
        "small_channels": SMALL,
        "realtime": realtime,
        "load_average_1min_before": load_before,
        "load_average_1min_after": load_average(),
        "cycle_phase": format!("{:?}", rt.cycle_phase),
        "late_p99_ratio_median": median(p99_ratios),
        "pooled": {
            "alone_late_us": pooled_a.summary_us(),
            "recording_late_us": pooled_b.summary_us(),
            "alone_late_p999_us": pooled_a.quantile(0.999) as f64 * 1e-3,
            "recording_late_p999_us": pooled_b.quantile(0.999) as f64 * 1e-3,
            "late_p99_ratio": pooled_b.quantile(0.99) as f64 / pooled_a.quantile(0.99).max(1) as f64,
        },
        "late_p50_ratio_median": median(p50_ratios),
        "alone": alone,
        "recording": recording,
    });
    print_json(args, &out)
}

/// Prints `out` on one line (`--json`) or indented.
fn print_json(args: &Args, out: &Value) -> anyhow::Result<ExitCode> {
    if args.json {
        println!("{out}");
    } else {
        println!("{}", serde_json::to_string_pretty(out)?);
    }
    Ok(ExitCode::SUCCESS)
}

/// Late starts of one traced run split by the recording's windows.
#[derive(Default)]
struct Split {
    /// Late starts while recording, ns.
    on: Histogram,
    /// Late starts while paused, ns.
    off: Histogram,
    /// Cycles in neither: before the first switch or within the guard after one.
    excluded: u64,
    /// Cycles while recording, guards included (the time images were recorded).
    on_with_guards: u64,
    /// Cycles before the first switch (the warm-up, when there is one).
    before_first: u64,
    /// Per window (after its guard): recording or not, and the cycles that started more
    /// than [`LATE_NS`] late; shows whether late cycles cluster in one condition's
    /// windows or in an episode across both.
    late_per_window: Vec<(bool, u32)>,
}

/// What `late_per_window` counts as a late start, ns.
const LATE_NS: u64 = 5_000;

/// Splits `trace`'s cycles by the state of the recording at each deadline: `switches`
/// are `(CLOCK_MONOTONIC ns, recording after the switch)` in time order; a cycle whose
/// deadline is before the first switch or less than `guard_ns` after the last one is
/// excluded.
fn split_by_window(trace: &rcs_core::CycleTrace, switches: &[(u64, bool)], guard_ns: u64) -> Split {
    let mut split = Split::default();
    let mut i = 0;
    for (&deadline, &late) in trace.deadline_mono_ns.iter().zip(&trace.late_ns) {
        while i < switches.len() && switches[i].0 <= deadline {
            i += 1;
        }
        // switches[i - 1] is the last one at or before the deadline
        let Some(&(at, on)) = i.checked_sub(1).and_then(|j| switches.get(j)) else {
            split.excluded += 1;
            split.before_first += 1;
            continue;
        };
        split.on_with_guards += u64::from(on);
        if deadline - at < guard_ns {
            split.excluded += 1;
            continue;
        }
        if on {
            split.on.record(late);
        } else {
            split.off.record(late);
        }
        if split.late_per_window.len() < i {
            split.late_per_window.resize(i, (false, 0));
        }
        let w = &mut split.late_per_window[i - 1];
        *w = (on, w.1 + u32::from(late > LATE_NS));
    }
    split
}

/// The order of the windows: pairs (on, off) or (off, on), each chosen by a fixed
/// SplitMix64 sequence, so no periodic disturbance lines up with one condition.
fn window_order(pairs: usize) -> Vec<bool> {
    let mut x = 0x9e37_79b9_7f4a_7c15u64;
    let mut out = Vec::with_capacity(2 * pairs);
    for _ in 0..pairs {
        x = x.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = x;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        let first = (z ^ (z >> 31)) & 1 == 1;
        out.extend([first, !first]);
    }
    out
}

/// The interrupt kinds of `/proc/interrupts` counted per window: the ones another
/// thread of the process can cause on the servo's CPU (TLB shootdowns and function
/// calls from `munmap` or `mprotect`, rescheduling), the local timer, and `DEV`, the
/// sum of the numbered device lines (a disk's completions land on whichever CPU its
/// interrupt's affinity names).
const IRQ_KINDS: [&str; 5] = ["TLB", "CAL", "RES", "LOC", "DEV"];

/// Per-CPU counts of [`IRQ_KINDS`] from `/proc/interrupts` (empty where unreadable).
fn irq_counts(buf: &mut String) -> Vec<Vec<u64>> {
    use std::io::Read;
    buf.clear();
    let ok = std::fs::File::open("/proc/interrupts")
        .and_then(|mut f| f.read_to_string(buf))
        .is_ok();
    if !ok {
        return vec![Vec::new(); IRQ_KINDS.len()];
    }
    parse_irqs(buf)
}

/// Per-CPU counts of [`IRQ_KINDS`] in the text of `/proc/interrupts`.
fn parse_irqs(text: &str) -> Vec<Vec<u64>> {
    let mut out = vec![Vec::new(); IRQ_KINDS.len()];
    for line in text.lines() {
        let mut f = line.split_whitespace();
        let Some(name) = f.next().and_then(|n| n.strip_suffix(':')) else {
            continue;
        };
        if let Some(i) = IRQ_KINDS.iter().position(|k| *k == name) {
            out[i] = f.map_while(|x| x.parse().ok()).collect();
        } else if name.bytes().all(|b| b.is_ascii_digit()) {
            let dev = &mut out[IRQ_KINDS.len() - 1];
            for (cpu, n) in f.map_while(|x| x.parse::<u64>().ok()).enumerate() {
                if dev.len() <= cpu {
                    dev.resize(cpu + 1, 0);
                }
                dev[cpu] += n;
            }
        }
    }
    out
}

/// What the window thread saw: each switch `(mono_ns, recording after it)` and the
/// interrupt counts at each switch and once more at the end.
struct Windows {
    switches: Vec<(u64, bool)>,
    irqs: Vec<Vec<Vec<u64>>>,
}

impl Windows {
    /// Interrupts of each kind on `cpu` per second, summed over the whole windows while
    /// recording and while paused: `{kind: [recording, paused]}`.
    fn irq_rates(&self, cpu: usize) -> Value {
        let mut out = serde_json::Map::new();
        for (kind, name) in IRQ_KINDS.iter().enumerate() {
            let (mut n, mut secs) = ([0u64; 2], [0f64; 2]);
            for (j, &(at, on)) in self.switches.iter().enumerate() {
                let (Some(a), Some(b)) = (self.irqs.get(j), self.irqs.get(j + 1)) else {
                    continue;
                };
                let count = |c: &Vec<Vec<u64>>| c.get(kind).and_then(|k| k.get(cpu)).copied();
                let (Some(x), Some(y)) = (count(a), count(b)) else {
                    continue;
                };
                let end = self.switches.get(j + 1).map_or(at, |s| s.0);
                let c = usize::from(!on);
                n[c] += y.saturating_sub(x);
                secs[c] += end.saturating_sub(at) as f64 * 1e-9;
            }
            let rate = |c: usize| (secs[c] > 0.0).then(|| n[c] as f64 / secs[c]);
            out.insert((*name).to_string(), json!([rate(0), rate(1)]));
        }
        Value::Object(out)
    }
}

/// Flips the recording at the starts of the windows, from a normal-priority thread, and
/// returns when it did each switch (the last window ends at `stop`).
fn toggle(
    switch: rcs_log::PauseSwitch,
    order: Vec<bool>,
    (warmup, window): (Duration, Duration),
    stop: Arc<AtomicBool>,
) -> Windows {
    let mut buf = String::with_capacity(1 << 14);
    if !warmup.is_zero() {
        // recording before the first window: its cycles precede the first switch
        switch.resume();
        std::thread::sleep(warmup);
    }
    let mut w = Windows {
        switches: Vec::with_capacity(order.len()),
        irqs: Vec::with_capacity(order.len() + 1),
    };
    let t0 = mono_ns();
    'windows: for (k, on) in order.into_iter().enumerate() {
        let at = t0 + k as u64 * window.as_nanos() as u64;
        while mono_ns() < at {
            if stop.load(Ordering::Relaxed) {
                break 'windows;
            }
            std::thread::sleep(Duration::from_millis(1).min(window));
        }
        if on {
            switch.resume();
        } else {
            switch.pause();
        }
        w.switches.push((mono_ns(), on));
        w.irqs.push(irq_counts(&mut buf));
    }
    while !stop.load(Ordering::Relaxed) {
        std::thread::sleep(Duration::from_millis(1));
    }
    // the end of the last window
    w.switches.push((mono_ns(), false));
    w.irqs.push(irq_counts(&mut buf));
    w
}

/// p50, p99, p99.9 and count of a histogram of ns, in us.
fn late_json(h: &Histogram) -> Value {
    json!({
        "cycles": h.count(),
        "p50": h.quantile(0.5) as f64 * 1e-3,
        "p99": h.quantile(0.99) as f64 * 1e-3,
        "p999": h.quantile(0.999) as f64 * 1e-3,
        "max": h.summary_us().max,
    })
}

fn p99_ratio(on: &Histogram, off: &Histogram) -> f64 {
    on.quantile(0.99) as f64 / off.quantile(0.99).max(1) as f64
}

/// `rcs bench record --paired`: one run per round, the recording paused and resumed in
/// windows, the servo's late starts split by window.
fn run_paired(args: &Args) -> anyhow::Result<ExitCode> {
    let setup = Setup::of(args)?;
    let window = Duration::from_secs_f64(args.window_ms.max(1.0) * 1e-3);
    let guard_ns = (args.guard_ms.max(0.0) * 1e6) as u64;
    let warmup = Duration::from_secs_f64(args.warmup_ms.max(0.0) * 1e-3);
    anyhow::ensure!(
        guard_ns < window.as_nanos() as u64,
        "--guard-ms {} must be shorter than --window-ms {}",
        args.guard_ms,
        args.window_ms
    );
    let pairs = ((setup.secs / window.as_secs_f64() / 2.0).ceil() as usize).max(1);
    let load_before = load_average();
    let (mut pooled_on, mut pooled_off) = (Histogram::default(), Histogram::default());
    let (mut ratios, mut rounds) = (Vec::new(), Vec::new());
    for round in 0..args.rounds.max(1) {
        let h = servo_hierarchy(setup.spin, setup.rt)?;
        let path = setup.log_path(round);
        let rec =
            HierarchyRecorder::start(&h, &path, setup.config.clone(), &setup.enc, &setup.options)?;
        let switch = rec.pause_switch();
        // paused until the first window (the start-up belongs to neither)
        switch.pause();
        let mut ex = setup.rt.executor(h);
        // the windows take `secs`, after the warm-up
        let run_s = setup.secs + warmup.as_secs_f64();
        ex.trace(Level::Servo, (run_s * 1000.0) as usize + 1000);
        let stop = Arc::new(AtomicBool::new(false));
        let toggler = {
            let (switch, stop) = (switch.clone(), Arc::clone(&stop));
            let order = window_order(pairs);
            std::thread::Builder::new()
                .name("bench-toggle".into())
                .spawn(move || toggle(switch, order, (warmup, window), stop))?
        };
        let (r, probe) = probed_run(&mut ex, run_s, setup.servo_cpu)?;
        stop.store(true, Ordering::Relaxed);
        let windows = toggler
            .join()
            .map_err(|_| anyhow::anyhow!("the window thread panicked"))?;
        // the last entry only ends the last window
        let switches = &windows.switches[..windows.switches.len().saturating_sub(1)];
        drop(ex);
        let report = rec.finish();
        let _ = std::fs::remove_file(&path);
        let report = report?;
        let trace = r
            .traces
            .first()
            .ok_or_else(|| anyhow::anyhow!("the servo level was not traced"))?;
        let split = split_by_window(trace, switches, guard_ns);
        pooled_on.merge(&split.on);
        pooled_off.merge(&split.off);
        let ratio = p99_ratio(&split.on, &split.off);
        ratios.push(ratio);
        // 1 kHz servo: one cycle per ms; the warm-up recorded too
        let warm = if warmup.is_zero() {
            0
        } else {
            split.before_first
        };
        let on_s = (split.on_with_guards + warm) as f64 * 1e-3;
        rounds.push(json!({
            "recording_late_us": late_json(&split.on),
            "paused_late_us": late_json(&split.off),
            "late_p99_ratio": ratio,
            "excluded_cycles": split.excluded,
            "late_over_5us_per_window": split
                .late_per_window
                .iter()
                .map(|&(on, n)| json!([if on { "rec" } else { "off" }, n]))
                .collect::<Vec<_>>(),
            "untraced_cycles": trace.untraced,
            "switches": switches.len(),
            "servo_cpu_irq_per_s_recording_paused": setup
                .servo_cpu
                .map(|c| windows.irq_rates(c)),
            "servo": servo_json(&r.diagnostics.levels[0]),
            "servo_probe": probe,
            "deadline_phase_us": r.deadline_phase_us,
            "image_mb_s_while_recording": image_bytes(&report) as f64 / 1e6 / on_s.max(1e-9),
            "written": report.total_written(),
            "dropped": report.total_dropped(),
            "pauses": report.pauses,
            "writer_cpu_s": report.writer_cpu_seconds,
            "writer_pinned": report.writer_pinned,
        }));
    }
    let out = json!({
        "design": "paired: one run per round, recording paused and resumed in windows",
        "seconds_per_run": setup.secs,
        "window_ms": args.window_ms,
        "guard_ms": args.guard_ms,
        "warmup_ms": args.warmup_ms,
        "rounds": args.rounds.max(1),
        "compression": args.compression,
        "servo_spin_us": args.spin_us,
        "image": format!("{W}x{H} mono8 every 1 ms"),
        "small_channels": SMALL,
        "load_average_1min_before": load_before,
        "load_average_1min_after": load_average(),
        "cycle_phase": format!("{:?}", setup.rt.cycle_phase),
        "late_p99_ratio_median": median(ratios),
        "pooled": {
            "recording_late_us": late_json(&pooled_on),
            "paused_late_us": late_json(&pooled_off),
            "late_p99_ratio": p99_ratio(&pooled_on, &pooled_off),
        },
        "per_round": rounds,
    });
    print_json(args, &out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn trace(deadlines_ms: &[u64], late_ns: &[u64]) -> rcs_core::CycleTrace {
        rcs_core::CycleTrace {
            level: Level::Servo,
            deadline_mono_ns: deadlines_ms.iter().map(|ms| ms * 1_000_000).collect(),
            late_ns: late_ns.to_vec(),
            exec_ns: vec![0; late_ns.len()],
            untraced: 0,
        }
    }

    #[test]
    fn cycles_go_to_the_window_of_their_deadline_minus_the_guards() {
        // switches: on at 10 ms, off at 20 ms, on at 30 ms; guard 2 ms
        let sw = [(10_000_000, true), (20_000_000, false), (30_000_000, true)];
        let ms: Vec<u64> = (5..40).collect();
        // late start = 1000 ns while on, 10 ns while off, so the split is visible
        let late: Vec<u64> = ms
            .iter()
            .map(|&t| {
                if (10..20).contains(&t) || t >= 30 {
                    1000
                } else {
                    10
                }
            })
            .collect();
        let s = split_by_window(&trace(&ms, &late), &sw, 2_000_000);
        // before 10: 5 excluded; guards 10-11, 20-21, 30-31: 6 excluded
        assert_eq!(s.excluded, 11);
        assert_eq!(s.before_first, 5);
        assert_eq!(s.on.count(), 8 + 8);
        assert_eq!(s.off.count(), 8);
        assert_eq!(s.on_with_guards, 20);
        // per window after its guard: none late (all under 5 us)
        assert_eq!(s.late_per_window, vec![(true, 0), (false, 0), (true, 0)]);
        let late = vec![6_000; ms.len()];
        let all_late = split_by_window(&trace(&ms, &late), &sw, 2_000_000);
        assert_eq!(
            all_late.late_per_window,
            vec![(true, 8), (false, 8), (true, 8)]
        );
        assert_eq!(s.on.summary_us().max, 1.0);
        assert_eq!(s.off.summary_us().max, 0.01);
        // a switch exactly at a deadline applies to it
        let s = split_by_window(&trace(&[10, 15], &[1, 1]), &sw, 0);
        assert_eq!((s.on.count(), s.off.count(), s.excluded), (2, 0, 0));
        // no switches: everything excluded
        let s = split_by_window(&trace(&[1, 2], &[1, 1]), &[], 0);
        assert_eq!(s.excluded, 2);
    }

    #[test]
    fn interrupts_are_rated_per_second_of_each_condition() {
        // on for 1 s, off for 2 s, on for 1 s; TLB counts on CPU 1 only
        let s = 1_000_000_000;
        let irq = |tlb: u64| vec![vec![0, tlb], vec![], vec![], vec![], vec![]];
        let w = Windows {
            switches: vec![(0, true), (s, false), (3 * s, true), (4 * s, false)],
            irqs: vec![irq(0), irq(100), irq(120), irq(300)],
        };
        let r = w.irq_rates(1);
        // recording: (100 + 180) / 2 s; paused: 20 / 2 s
        assert_eq!(r["TLB"], json!([140.0, 10.0]));
        // a kind /proc/interrupts did not list has no rate
        assert_eq!(r["CAL"], json!([null, null]));
        assert_eq!(w.irq_rates(5)["TLB"], json!([null, null]));
        // this machine's file parses (where there is one)
        let mut buf = String::new();
        let c = irq_counts(&mut buf);
        assert_eq!(c.len(), IRQ_KINDS.len());
        let text = "           CPU0       CPU1\n \
                    24:          1          0  IO-APIC   5-edge      ACPI:Ged\n \
                    36:          0    2637812 PCI-MSIX-0000:00:02.0   1-edge      virtio1-req.0\n\
                    LOC:   19563087   21516259   Local timer interrupts\n\
                    TLB:    1602361    1564842   TLB shootdowns\n\
                    ERR:          0\n";
        let c = parse_irqs(text);
        assert_eq!(c[0], vec![1602361, 1564842]);
        assert_eq!(c[3], vec![19563087, 21516259]);
        assert_eq!(c[4], vec![1, 2637812], "device lines summed per CPU");
        assert!(c[1].is_empty(), "no CAL line");
    }

    #[test]
    fn every_pair_of_windows_has_one_of_each_in_a_mixed_order() {
        let o = window_order(64);
        assert_eq!(o.len(), 128);
        assert!(o.chunks(2).all(|p| p[0] != p[1]));
        let on_first = o.chunks(2).filter(|p| p[0]).count();
        assert!((16..=48).contains(&on_first), "{on_first}");
        assert_eq!(window_order(64), o, "deterministic");
    }
}
