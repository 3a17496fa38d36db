use sidefx_sim::episode::{EpisodeConfig, episode_seed, run_episode};
use sidefx_sim::tasks::TaskKind;
fn main() {
    let args: Vec<String> = std::env::args().collect();
    let n: u64 = args.get(1).map(|s| s.parse().unwrap()).unwrap_or(6);
    let res: Option<u32> = args.get(2).map(|s| s.parse().unwrap()).filter(|r| *r > 0);
    let mut cfg = EpisodeConfig::default();
    cfg.resolution = res;
    cfg.injection.rate = args.get(3).map(|s| s.parse().unwrap()).unwrap_or(0.5);
    let t0 = std::time::Instant::now();
    let mut frames = 0;
    for i in 0..n {
        let task = TaskKind::ALL[(i % 3) as usize];
        let t = std::time::Instant::now();
        let inj = cfg.injection.choose(task, 7, (i / 3) as usize);
        let ep = run_episode(task, episode_seed(7, i), inj, &cfg);
        frames += ep.frames.len();
        let pos = ep.labels.steps.iter().filter(|s| s.is_positive()).count();
        println!(
            "{i} {:?} inj={:?} done={} frames={} pos={} success={:?} hold={} {:.2}s",
            task,
            ep.injection,
            ep.injected(),
            ep.frames.len(),
            pos,
            ep.subtask_success,
            ep.goals_hold_at_end,
            t.elapsed().as_secs_f64()
        );
        for e in &ep.labels.events {
            println!(
                "    {:?} {} {:?} d={:.3} r={:.1}",
                e.kind, e.object_name, e.frames, e.translation, e.rotation_deg
            );
        }
        for p in &ep.primitives {
            if p.error.is_some() || p.planned.injected.is_some() {
                println!(
                    "    prim {:?} {} {:?} err={:?}",
                    p.planned.injected, p.planned.why, p.frames, p.error
                );
            }
        }
    }
    println!(
        "{} frames in {:.2}s = {:.0} fps",
        frames,
        t0.elapsed().as_secs_f64(),
        frames as f64 / t0.elapsed().as_secs_f64()
    );
}
