//! `rcs bench core --json`: measure the runtime's hot paths. `rcs bench record --json`:
//! the servo level's late start alone and while recording (issue 7).

use std::hint::black_box;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use rcs_core::blackboard::standalone_entry;
use rcs_core::{
    CyclePhase, HierarchyConfig, HierarchyTime, Level, LevelConfig, NodeConfig, OverrunPolicy,
    PeriodSpec, RealTimeExecutor, Registry, SimExecutor, ThreadOptions,
};

use serde_json::json;

/// What to benchmark.
#[derive(clap::ValueEnum, Clone, Copy, Debug)]
pub enum Target {
    /// The rcs-core runtime: blackboard, real-time jitter, simulated throughput.
    Core,
    /// A 1 kHz servo level alone, then recording a 256x256 gray image and 20 small
    /// channels every cycle: late start both ways, their ratio, MB/s and drops.
    Record,
}

/// Measure the runtime.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// What to benchmark.
    pub target: Target,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
    /// Seconds of the 1 kHz servo jitter run.
    #[arg(long, default_value_t = 10.0)]
    pub jitter_s: f64,
    /// Final spin before each servo deadline, us.
    #[arg(long, default_value_t = 100.0)]
    pub spin_us: f64,
    /// Size the servo's spin from its measured wake-up latency at the start of each run
    /// (the file's `spin_us: auto`) instead of `--spin-us`; the chosen spin is reported
    /// in the servo's `realtime` outcomes.
    #[arg(long)]
    pub auto_spin: bool,
    /// Also run 200 nodes over 4 levels in real time for this many seconds (0: skip).
    #[arg(long, default_value_t = 0.0)]
    pub soak_s: f64,
    /// Short runs (for tests): 0.2 s jitter, fewer iterations.
    #[arg(long)]
    pub quick: bool,
    /// Ask for SCHED_FIFO in the real-time runs: this priority for the servo level, one
    /// less per level above (rate-monotonic). Granted or refused, reported, never fatal.
    #[arg(long)]
    pub rt_priority: Option<u8>,
    /// Pin the servo thread to the last CPU and the other levels to the CPUs before it.
    #[arg(long)]
    pub pin: bool,
    /// mlockall in the real-time runs (reported, never fatal).
    #[arg(long)]
    pub lock_memory: bool,
    /// `record`: seconds of each run (alone, recording).
    #[arg(long, default_value_t = 10.0)]
    pub record_s: f64,
    /// `record`: pairs of runs (alone, recording), alternating.
    #[arg(long, default_value_t = 1)]
    pub rounds: u32,
    /// `record`: chunk compression (zstd, lz4, none).
    #[arg(long, default_value = "lz4")]
    pub compression: String,
    /// `record`: directory of the log (deleted after each run); default: the temp dir.
    #[arg(long)]
    pub record_dir: Option<std::path::PathBuf>,
    /// Where the real-time runs put the deadlines (the file's `cycle_phase`):
    /// `avoid_tick` (halfway between whole milliseconds, clear of the kernel tick),
    /// `free` (wherever the start falls), or microseconds after each millisecond.
    #[arg(long, default_value = "avoid_tick", value_parser = parse_cycle_phase)]
    pub cycle_phase: CyclePhase,
    /// `record`: instead of separate runs alone and recording, one run per round with
    /// the recording paused and resumed in windows of `--window-ms` (each pair of
    /// windows in a random order), the servo's late starts split by window: both
    /// conditions see the same host-noise episodes.
    #[arg(long)]
    pub paired: bool,
    /// `record --paired`: length of each window, ms.
    #[arg(long, default_value_t = 500.0)]
    pub window_ms: f64,
    /// `record --paired`: cycles this long after each switch belong to neither window
    /// (the writer drains what was queued before a pause), ms.
    #[arg(long, default_value_t = 100.0)]
    pub guard_ms: f64,
    /// `record --paired`: record this long before the first window, left out of both
    /// conditions (the recording's start-up: first allocations, first chunks), ms.
    #[arg(long, default_value_t = 0.0)]
    pub warmup_ms: f64,
}

/// `--cycle-phase`: `avoid_tick`, `free` or microseconds (0 to below 1000).
fn parse_cycle_phase(s: &str) -> Result<CyclePhase, String> {
    match s {
        "avoid_tick" => Ok(CyclePhase::AvoidTick),
        "free" => Ok(CyclePhase::Free),
        _ => match s.parse::<f64>() {
            Ok(us) if (0.0..1000.0).contains(&us) => {
                Ok(CyclePhase::Offset(Duration::from_nanos((us * 1e3) as u64)))
            }
            _ => Err(format!(
                "`{s}`: expected avoid_tick, free or microseconds from 0 to below 1000"
            )),
        },
    }
}

/// The real-time options of the runs, from the command line.
#[derive(Clone, Copy)]
pub(crate) struct RtOptions {
    pub(crate) rt_priority: Option<u8>,
    pub(crate) pin: bool,
    pub(crate) lock_memory: bool,
    pub(crate) auto_spin: bool,
    pub(crate) cycle_phase: CyclePhase,
}

impl RtOptions {
    /// From the command line.
    pub(crate) fn of(args: &Args) -> Self {
        RtOptions {
            rt_priority: args.rt_priority,
            pin: args.pin,
            lock_memory: args.lock_memory,
            auto_spin: args.auto_spin,
            cycle_phase: args.cycle_phase,
        }
    }

    /// A real-time executor for `h` with these options' cycle phase.
    pub(crate) fn executor(&self, h: rcs_core::Hierarchy) -> RealTimeExecutor {
        let mut ex = RealTimeExecutor::new(h);
        ex.cycle_phase(self.cycle_phase);
        ex
    }

    /// Thread options of the level at `index` (0: servo).
    pub(crate) fn thread(&self, index: usize) -> ThreadOptions {
        let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
        ThreadOptions {
            rt_priority: self
                .rt_priority
                .map(|p| p.saturating_sub(index as u8).max(1)),
            cpu: self.pin.then(|| {
                if index == 0 || cpus < 2 {
                    cpus - 1
                } else {
                    (index - 1) % (cpus - 1)
                }
            }),
            auto_spin: self.auto_spin && index == 0,
        }
    }
}

/// On-CPU time of the calling thread in ns (Linux `/proc/thread-self/schedstat`), so a
/// figure can be given per CPU second as well as per wall second on a loaded machine.
fn thread_cpu_ns() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    s.split_whitespace().next()?.parse().ok()
}

/// A timer of wall and on-CPU time.
struct Timer {
    wall: Instant,
    cpu: Option<u64>,
}

impl Timer {
    fn start() -> Self {
        Timer {
            cpu: thread_cpu_ns(),
            wall: Instant::now(),
        }
    }
    /// (wall ns, on-CPU ns)
    fn stop(&self) -> (f64, Option<f64>) {
        let wall = self.wall.elapsed().as_nanos() as f64;
        let cpu = match (self.cpu, thread_cpu_ns()) {
            (Some(a), Some(b)) => Some(b.saturating_sub(a) as f64),
            _ => None,
        };
        (wall, cpu)
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Median per-op (wall ns, on-CPU ns) over batches.
fn per_op(batches: usize, iters: u64, mut batch: impl FnMut()) -> (f64, Option<f64>) {
    let mut wall = Vec::new();
    let mut cpu = Vec::new();
    for _ in 0..batches {
        let t = Timer::start();
        batch();
        let (w, c) = t.stop();
        wall.push(w / iters as f64);
        if let Some(c) = c {
            cpu.push(c / iters as f64);
        }
    }
    let cpu = (!cpu.is_empty()).then(|| median(cpu));
    (median(wall), cpu)
}

fn blackboard_ns(iters: u64, batches: usize) -> (f64, Option<f64>) {
    let (mut w, mut r) = standalone_entry::<[u64; 2]>("bench", 0);
    let mut base = 0;
    per_op(batches, iters, || {
        for i in base..base + iters {
            w.write(HierarchyTime(i), black_box([i, i ^ 7]));
            let v = r.read().map_or([0; 2], |s| s.value);
            black_box(v);
        }
        base += iters;
    })
}

fn watch_ns(iters: u64, batches: usize) -> (f64, Option<f64>) {
    let (tx, mut rx) = tokio::sync::watch::channel([0u64; 2]);
    per_op(batches, iters, || {
        for i in 0..iters {
            let _ = tx.send(black_box([i, i ^ 7]));
            let v = *rx.borrow_and_update();
            black_box(v);
        }
    })
}

pub(crate) fn levels(
    cfg: HierarchyConfig,
    spin: Duration,
    all: bool,
    rt: RtOptions,
) -> HierarchyConfig {
    let level = |index: usize, level: Level, period_ms: f64, spin: Option<Duration>| LevelConfig {
        level,
        period: PeriodSpec::Millis(period_ms),
        overrun: OverrunPolicy::Skip,
        spin,
        thread: rt.thread(index),
        loc: None,
    };
    let mut cfg = cfg.level_config(level(0, Level::Servo, 1.0, Some(spin)));
    cfg.lock_memory = rt.lock_memory;
    if all {
        cfg = cfg
            .level_config(level(1, Level::Prim, 50.0, None))
            .level_config(level(2, Level::EMove, 250.0, None))
            .level_config(level(3, Level::Task, 1000.0, None));
    }
    cfg
}

fn two_hundred_nodes(spin: Duration, rt: RtOptions) -> anyhow::Result<rcs_core::Hierarchy> {
    let mut cfg = levels(HierarchyConfig::new("bench200"), spin, true, rt);
    for i in 0..200 {
        let level = [Level::Servo, Level::Prim, Level::EMove, Level::Task][i % 4];
        cfg = cfg.node(
            NodeConfig::kind(&format!("n{i}"), "counter", level).wire("out", &format!("e{i}")),
        );
    }
    Ok(cfg.build(&Registry::with_builtins())?)
}

pub(crate) fn load_average() -> Option<f64> {
    std::fs::read_to_string("/proc/loadavg")
        .ok()?
        .split_whitespace()
        .next()?
        .parse()
        .ok()
}

/// Runs `args`.
pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    if let Target::Record = args.target {
        return crate::bench_record::run(&args);
    }
    let (iters, batches) = if args.quick {
        (20_000, 5)
    } else {
        (1_000_000, 21)
    };
    let (bb, bb_cpu) = blackboard_ns(iters, batches);
    let (watch, watch_cpu) = watch_ns(iters, batches);

    let spin = Duration::from_nanos((args.spin_us.max(0.0) * 1e3) as u64);
    let rt_opts = RtOptions::of(&args);
    let none = RtOptions {
        rt_priority: None,
        pin: false,
        lock_memory: false,
        auto_spin: false,
        cycle_phase: CyclePhase::Free,
    };
    let jitter_s = if args.quick { 0.2 } else { args.jitter_s };
    let servo = levels(HierarchyConfig::new("servo"), spin, false, rt_opts)
        .node(NodeConfig::kind("tick", "counter", Level::Servo).wire("out", "tick"))
        .build(&Registry::with_builtins())?;
    let mut rt = rt_opts.executor(servo);
    let report = rt.run_for(Duration::from_secs_f64(jitter_s))?;
    let servo_level = &report.diagnostics.levels[0];
    let jitter = servo_level.late_start_us;

    let mut sim = SimExecutor::new(two_hundred_nodes(spin, none)?);
    let wall_target = if args.quick { 0.2 } else { 2.0 };
    let t = Timer::start();
    while t.wall.elapsed().as_secs_f64() < wall_target {
        sim.run_for(Duration::from_secs(10));
    }
    let (wall_ns, cpu_ns) = t.stop();
    let sim_rate = sim.node_cycles() as f64 / (wall_ns * 1e-9);
    let sim_rate_cpu = cpu_ns.map(|c| sim.node_cycles() as f64 / (c * 1e-9));

    let mut out = json!({
        "blackboard_write_read_ns": bb,
        "watch_baseline_ns": watch,
        "blackboard_over_watch": bb / watch,
        "servo_1khz_jitter_us": { "p50": jitter.p50, "p99": jitter.p99, "max": jitter.max },
        "servo_1khz_cycles": servo_level.cycles,
        "servo_1khz_overruns": servo_level.overruns,
        "servo_1khz_seconds": jitter_s,
        "servo_1khz_realtime": servo_level.realtime,
        "servo_deadline_phase_us": report.deadline_phase_us,
        "memory_lock": report.memory_lock,
        "servo_spin_us": args.spin_us,
        "sim_node_cycles_per_s": sim_rate,
        "sim_nodes": 200,
        // per on-CPU time of the measuring thread: what an idle core would give
        "blackboard_write_read_cpu_ns": bb_cpu,
        "watch_baseline_cpu_ns": watch_cpu,
        "sim_node_cycles_per_cpu_s": sim_rate_cpu,
        "load_average_1min": load_average(),
    });
    if args.soak_s > 0.0 {
        let load_before = load_average();
        let mut rt = rt_opts.executor(two_hundred_nodes(spin, rt_opts)?);
        rt.probe(Level::Servo, 256);
        let sampler = crate::bench_record::StatSampler::start(Duration::from_millis(5));
        let r = rt.run_for(Duration::from_secs_f64(args.soak_s))?;
        let samples = sampler.finish();
        let s = &r.diagnostics.levels[0];
        let servo_cpu = rt_opts.thread(0).cpu;
        out["rt_200_nodes"] = json!({
            "seconds": args.soak_s,
            "load_average_1min_before": load_before,
            "load_average_1min_after": load_average(),
            "memory_lock": r.memory_lock,
            "servo_overruns": s.overruns,
            "servo_late_us": s.late_start_us,
            "deadline_phase_us": r.deadline_phase_us,
            "servo_exec_us": s.exec_us,
            "levels": r.diagnostics.levels,
            "servo_probe": crate::bench_record::probe_json(r.probes.first(), &samples, servo_cpu),
            "machine": samples.summary(),
        });
    }
    if args.json {
        println!("{out}");
    } else {
        println!("{}", serde_json::to_string_pretty(&out)?);
    }
    Ok(ExitCode::SUCCESS)
}
