//! Criterion benches of the runtime's hot paths (the same as `rcs bench core`).

use criterion::{Criterion, criterion_group, criterion_main};
use rcs_core::blackboard::standalone_entry;
use rcs_core::{
    HierarchyConfig, HierarchyTime, Level, NodeConfig, PeriodSpec, Registry, SimExecutor,
};
use std::hint::black_box;
use std::time::Duration;

fn blackboard(c: &mut Criterion) {
    let (mut w, mut r) = standalone_entry::<[u64; 2]>("b", 0);
    let mut i = 0u64;
    c.bench_function("blackboard_write_read_16B", |b| {
        b.iter(|| {
            i += 1;
            w.write(HierarchyTime(i), black_box([i, i]));
            black_box(r.read().map(|s| s.value))
        })
    });
}

/// The previous design in the same run, for the ratio: an `arc-swap` cell whose writer
/// recycles the value before last through `Arc::get_mut` (what the blackboard did before
/// its slot scheme).
fn arc_swap_baseline(c: &mut Criterion) {
    use arc_swap::ArcSwapOption;
    use std::sync::Arc;
    let cell: ArcSwapOption<(u64, [u64; 2])> = ArcSwapOption::empty();
    let mut spare: Option<Arc<(u64, [u64; 2])>> = None;
    let mut i = 0u64;
    c.bench_function("arc_swap_write_read_16B", |b| {
        b.iter(|| {
            i += 1;
            let v = black_box([i, i]);
            let fresh = match spare.take() {
                Some(mut a) => match Arc::get_mut(&mut a) {
                    Some(slot) => {
                        *slot = (i, v);
                        a
                    }
                    None => Arc::new((i, v)),
                },
                None => Arc::new((i, v)),
            };
            spare = cell.swap(Some(fresh));
            black_box(cell.load().as_ref().map(|s| s.1))
        })
    });
}

fn sim_200_nodes(c: &mut Criterion) {
    let mut cfg = HierarchyConfig::new("b")
        .level(Level::Servo, PeriodSpec::Millis(1.0))
        .level(Level::Prim, PeriodSpec::Millis(50.0))
        .level(Level::EMove, PeriodSpec::Millis(250.0))
        .level(Level::Task, PeriodSpec::Millis(1000.0));
    for n in 0..200 {
        let level = [Level::Servo, Level::Prim, Level::EMove, Level::Task][n % 4];
        cfg = cfg.node(
            NodeConfig::kind(&format!("n{n}"), "counter", level).wire("out", &format!("e{n}")),
        );
    }
    let mut sim = SimExecutor::new(cfg.build(&Registry::with_builtins()).expect("valid"));
    // 1 s of hierarchy time = 50 * (1000 + 20 + 4 + 1) = 51 250 node cycles
    c.bench_function("sim_200_nodes_1s", |b| {
        b.iter(|| sim.run_for(Duration::from_secs(1)))
    });
}

criterion_group!(benches, blackboard, arc_swap_baseline, sim_200_nodes);
criterion_main!(benches);
