//! `sacmoe bench`: training speed, measured (never asserted in tests). Reports SAC training
//! steps/s on Pendulum (env step + gradient step), gradient updates/s at the paper's sizes, the
//! machine's f32 matmul peak and the fraction of it an update reaches, and peak memory; with
//! `--peers`, stable-baselines3's SAC and SBX's (SB3 on JAX) on the same workloads, measured
//! alternately in the same run.

use std::path::PathBuf;
use std::process::{Command, ExitCode};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use serde_json::{json, Value};
use tch::Device;

use sacmoe_agent::device::{parse_device, set_threads};
use sacmoe_agent::kernels::KernelPath;
use sacmoe_agent::train::{self, RunOptions};
use sacmoe_agent::update::{DeviceBatch, Phase, PhaseTimes};
use sacmoe_agent::Sac;
use sacmoe_core::config::{Algo, Dispatch, Kernels, Precision, RawConfig};
use sacmoe_core::replay::ReplayBuffer;
use sacmoe_core::seed::{stream, Rng};

#[derive(clap::Args)]
pub struct BenchArgs {
    /// Print one JSON object instead of a table.
    #[arg(long)]
    json: bool,
    /// Also measure stable-baselines3 and SBX (SB3 on JAX, pinned to one core per thread;
    /// both installed into the project's venv on first use).
    #[arg(long)]
    peers: bool,
    /// Gradient updates per measurement.
    #[arg(long, default_value_t = 300)]
    updates: usize,
    /// Pendulum training steps per measurement (after learning_starts).
    #[arg(long, default_value_t = 1000)]
    train_steps: usize,
    /// Alternating rounds (ours, SB3, ours, SB3, ...); the median is reported.
    #[arg(long, default_value_t = 3)]
    rounds: usize,
    /// Instead of the speed table: the time of each phase of one update (µs, median over the
    /// rounds) for SAC and SAC-MoE at both sizes, one thread.
    #[arg(long, conflicts_with = "peers")]
    breakdown: bool,
    /// The number formats of our products to measure (auto, f32, bf16; auto is what training
    /// takes on this machine: bf16 on a CPU with bf16 instructions, else f32); bf16 keys and
    /// lines say so.
    #[arg(long, value_delimiter = ',', default_value = "f32", value_parser = str::parse::<Precision>)]
    precision: Vec<Precision>,
    /// Thread counts to measure.
    #[arg(long, value_delimiter = ',', default_value = "1,2")]
    threads: Vec<usize>,
    /// The library of our f32 products on the CPU (auto, mkl, onednn), as `sac.kernels`; auto
    /// is what training takes on this machine (oneDNN on AMD Zen 5 and later, MKL elsewhere).
    #[arg(long, default_value = "auto", value_parser = str::parse::<Kernels>)]
    kernels: Kernels,
    /// Where our networks (and SB3's) run: cpu, cuda or cuda:N. On a GPU, SBX is left out (its
    /// JAX is pinned to the CPU) and the matmul peak is the GPU's.
    #[arg(long, default_value = "cpu")]
    device: String,
}

const SIZES: &[(usize, usize)] = &[(17, 6), (288, 2)];
const SB3_PIN: &[&str] = &["stable-baselines3==2.7.1", "gymnasium==1.2.2"];
// SBX depends on stable-baselines3: pinning it again keeps pip from upgrading SB3 under it.
const SBX_PIN: &[&str] = &["sbx-rl==0.23.0", "jax[cpu]==0.6.2", "stable-baselines3==2.7.1", "gymnasium==1.2.2"];

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    if v.is_empty() {
        f64::NAN
    } else {
        v[v.len() / 2]
    }
}

/// Peak resident memory of this process (VmHWM), in MiB.
pub(crate) fn peak_rss_mib() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

/// Waits for the work queued on `device` (a GPU runs it asynchronously), so that a timing
/// covers it.
fn sync(device: Device) {
    if let Device::Cuda(i) = device {
        tch::Cuda::synchronize(i as i64);
    }
}

/// GFLOP/s of an `n^3` f32 product `x w^T` (the best of a few) on `device` through `path`
/// (the networks' `linear`: libtorch's, which is MKL's sgemm on an x86 CPU, or oneDNN's f32
/// linear on the same dense tensors). Products run until 0.2 s have passed, at least 3 times.
fn product_gflops(threads: usize, device: Device, n: i64, path: KernelPath) -> f64 {
    set_threads(threads);
    let x = tch::Tensor::randn([n, n], (tch::Kind::Float, device));
    let w = tch::Tensor::randn([n, n], (tch::Kind::Float, device));
    let _ = tch::no_grad(|| path.linear(&x, &w, None));
    let (mut best, start, mut runs) = (0.0f64, Instant::now(), 0);
    while runs < 3 || start.elapsed().as_secs_f64() < 0.2 {
        let t = Instant::now();
        let y = tch::no_grad(|| path.linear(&x, &w, None));
        let _ = y.double_value(&[0, 0]);
        best = best.max(2.0 * (n * n * n) as f64 / t.elapsed().as_secs_f64() / 1e9);
        runs += 1;
    }
    best
}

/// Our update on a replay buffer of random transitions, as the benchmark drives it.
struct UpdateBench {
    sac: Sac,
    buf: ReplayBuffer,
    sample_rng: Rng,
    noise: Rng,
}

impl UpdateBench {
    /// SAC at the given sizes on `device`; with `moe`, SAC-MoE with that expert dispatch.
    /// Warmed up.
    fn new(
        obs: usize,
        act: usize,
        threads: usize,
        moe: Option<Dispatch>,
        precision: Precision,
        kernels: Kernels,
        device: Device,
    ) -> Self {
        set_threads(threads);
        let mut raw = RawConfig::default();
        raw.sac.precision = precision;
        raw.sac.kernels = kernels;
        if let Some(dispatch) = moe {
            raw.algo = Algo::SacMoe;
            raw.moe.dispatch = dispatch;
        }
        let sac = Sac::from_config(obs, act, &raw, &mut stream(0, "init"), device);
        let mut buf = ReplayBuffer::new(obs, act, 5_000);
        let mut rng = stream(0, "bench");
        use rand::Rng as _;
        for _ in 0..5_000 {
            let o: Vec<f32> = (0..obs).map(|_| rng.random_range(-1.0..1.0)).collect();
            let a: Vec<f32> = (0..act).map(|_| rng.random_range(-1.0..1.0)).collect();
            buf.push(&o, &a, rng.random_range(-1.0..1.0), &o, false, false).expect("shapes");
        }
        let mut bench = Self { sac, buf, sample_rng: stream(0, "buffer"), noise: stream(0, "update") };
        let mut discard = PhaseTimes::default();
        for _ in 0..20 {
            bench.step(&mut discard);
        }
        sync(device);
        bench
    }

    /// One update; the batch's sampling and upload go into the noise phase's time.
    fn step(&mut self, times: &mut PhaseTimes) {
        let t = Instant::now();
        let b = self.buf.sample(256, &mut self.sample_rng).expect("filled");
        let b = DeviceBatch::new(&b, &self.sac);
        times.0[Phase::Noise as usize] += t.elapsed().as_secs_f64();
        self.sac.update_timed(&b, &mut self.noise, times);
    }
}

/// What one measurement of ours runs: the sizes, the threads, the number format, the f32
/// products' library and the device.
#[derive(Clone, Copy)]
struct Workload {
    obs: usize,
    act: usize,
    threads: usize,
    precision: Precision,
    kernels: Kernels,
    device: Device,
}

/// (updates/s, GFLOP/s, multiply-adds of one update's products) of `n` of our SAC updates;
/// with `moe`, SAC-MoE's with that expert dispatch.
fn our_updates(w: Workload, n: usize, moe: Option<Dispatch>) -> (f64, f64, usize) {
    let mut bench = UpdateBench::new(w.obs, w.act, w.threads, moe, w.precision, w.kernels, w.device);
    let mut times = PhaseTimes::default();
    let t = Instant::now();
    for _ in 0..n {
        bench.step(&mut times);
    }
    sync(w.device);
    let ups = n as f64 / t.elapsed().as_secs_f64();
    let macs = bench.sac.update_macs(256);
    (ups, 2.0 * macs as f64 * ups / 1e9, macs)
}

/// Microseconds per update in each phase (median over `rounds` of `n` updates each), for
/// `bench --breakdown`.
fn our_breakdown(
    obs: usize,
    act: usize,
    n: usize,
    rounds: usize,
    moe: Option<Dispatch>,
    precision: Precision,
    kernels: Kernels,
) -> Vec<f64> {
    let mut bench = UpdateBench::new(obs, act, 1, moe, precision, kernels, Device::Cpu);
    let per_round: Vec<PhaseTimes> = (0..rounds)
        .map(|_| {
            let mut times = PhaseTimes::default();
            for _ in 0..n {
                bench.step(&mut times);
            }
            times
        })
        .collect();
    Phase::ALL.iter().map(|&p| 1e6 * median(per_round.iter().map(|t| t.0[p as usize]).collect()) / n as f64).collect()
}

/// `bench --breakdown`: a row per phase, a column per workload, µs per update and share.
fn breakdown(args: &BenchArgs) -> Result<ExitCode> {
    let mut report = serde_json::Map::new();
    let mut columns = Vec::new();
    for &precision in &args.precision {
        for &(obs, act) in SIZES {
            for (name, moe) in [("sac", None), ("sac_moe", Some(Dispatch::Gathered))] {
                let us = our_breakdown(obs, act, args.updates, args.rounds, moe, precision, args.kernels);
                let phases: serde_json::Map<String, Value> =
                    Phase::ALL.iter().zip(&us).map(|(p, v)| (p.name().to_string(), json!(v))).collect();
                report.insert(format!("{name}_obs{obs}_act{act}_{}_us", precision.name()), Value::Object(phases));
                let label = if moe.is_some() { "SAC-MoE" } else { "SAC" };
                columns.push((format!("{label} {obs} {}", precision.name()), us));
            }
        }
    }
    if args.json {
        println!("{}", Value::Object(report));
        return Ok(ExitCode::SUCCESS);
    }
    println!(
        "µs per update, one thread, batch 256, [256, 256] (median of {} rounds of {} updates)",
        args.rounds, args.updates
    );
    print!("{:<24}", "phase");
    for (c, _) in &columns {
        print!("{c:>18}");
    }
    println!();
    let totals: Vec<f64> = columns.iter().map(|(_, us)| us.iter().sum()).collect();
    for (i, p) in Phase::ALL.iter().enumerate() {
        print!("{:<24}", p.name());
        for ((_, us), total) in columns.iter().zip(&totals) {
            print!("{:>10.0} ({:>4.1}%)", us[i], 100.0 * us[i] / total);
        }
        println!();
    }
    print!("{:<24}", "total");
    for total in &totals {
        print!("{total:>10.0}        ");
    }
    println!();
    Ok(ExitCode::SUCCESS)
}

/// Training steps/s on Pendulum, after learning_starts and a warm-up, through the real loop.
fn our_train(threads: usize, n: usize, precision: Precision, kernels: Kernels, device: Device) -> Result<f64> {
    let dir = tempfile_dir()?;
    let run = |steps: usize, out: PathBuf| -> Result<f64> {
        let raw = RawConfig::default().with_overrides(&[
            "env.name=\"pendulum\"".into(),
            format!("train.steps={steps}"),
            "train.eval_every=0".into(),
            "train.eval_episodes=1".into(),
            "train.save_replay=false".into(),
            format!("sac.precision={:?}", precision.name()),
            format!("sac.kernels={:?}", kernels.name()),
        ])?;
        let opts = RunOptions { out, seed: 0, device, threads, command_line: "bench".into() };
        let t = Instant::now();
        train::train(raw.validate()?, opts, &mut |_| {})?;
        Ok(t.elapsed().as_secs_f64())
    };
    // The difference of two runs removes learning_starts, set-up and the final evaluation.
    let short = run(300, dir.join("a"))?;
    let long = run(300 + n, dir.join("b"))?;
    let _ = std::fs::remove_dir_all(&dir);
    Ok(n as f64 / (long - short).max(1e-9))
}

fn tempfile_dir() -> Result<PathBuf> {
    let d = std::env::temp_dir().join(format!("sacmoe-bench-{}", std::process::id()));
    std::fs::create_dir_all(&d)?;
    Ok(d)
}

pub(crate) fn python() -> Result<PathBuf> {
    let venv = std::env::var("SACMOE_VENV")
        .context("SACMOE_VENV is not set: run the benchmark through ./sacmoe, which sets up the project's venv")?;
    Ok(PathBuf::from(venv).join("bin/python"))
}

fn ensure_sb3(py: &PathBuf) -> Result<()> {
    ensure_python_packages(py, "stable_baselines3, gymnasium", SB3_PIN)
}

/// Installs the pinned `pins` into the project's venv unless `modules` already import.
pub(crate) fn ensure_python_packages(py: &PathBuf, modules: &str, pins: &[&str]) -> Result<()> {
    let ok = Command::new(py).args(["-c", &format!("import {modules}")]).output().map(|o| o.status.success());
    if ok.unwrap_or(false) {
        return Ok(());
    }
    eprintln!("bench: installing {} into the project's venv (one time)", pins.join(" "));
    let st =
        Command::new(py).args(["-m", "pip", "install", "-q", "--disable-pip-version-check"]).args(pins).status()?;
    if !st.success() {
        bail!("installing {} failed; check that PyPI is reachable", pins.join(" "));
    }
    Ok(())
}

/// The peer whose script `experiments/<name>_bench.py` measures it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Peer {
    Sb3,
    Sbx,
}

impl Peer {
    fn script(self) -> &'static str {
        match self {
            Peer::Sb3 => concat!(env!("CARGO_MANIFEST_DIR"), "/../../experiments/sb3_bench.py"),
            Peer::Sbx => concat!(env!("CARGO_MANIFEST_DIR"), "/../../experiments/sbx_bench.py"),
        }
    }
}

fn peer(which: Peer, py: &PathBuf, args: &[String]) -> Result<Value> {
    let script = which.script();
    let out = Command::new(py).arg(script).args(args).output().with_context(|| format!("running {script}"))?;
    if !out.status.success() {
        bail!("{script} failed: {}", String::from_utf8_lossy(&out.stderr));
    }
    let text = String::from_utf8_lossy(&out.stdout);
    let last = text.lines().last().unwrap_or("{}");
    Ok(serde_json::from_str(last)?)
}

/// A peer's SAC updates/s at the given sizes (SB3 with the PyTorch MoE actor when `moe`), on
/// `device` (SB3; SBX runs on the CPU).
fn peer_updates(which: Peer, py: &PathBuf, w: Workload, n: usize, moe: bool) -> Result<f64> {
    let mut a: Vec<String> =
        ["updates", "--obs", &w.obs.to_string(), "--act", &w.act.to_string()].map(String::from).into();
    a.extend(["--threads".into(), w.threads.to_string(), "--n".into(), n.to_string()]);
    a.extend(["--device".into(), torch_device_name(w.device)]);
    if moe {
        a.push("--moe".into());
    }
    Ok(peer(which, py, &a)?["updates_per_s"].as_f64().unwrap_or(f64::NAN))
}

/// `device` as PyTorch names it (`cpu`, `cuda:0`).
fn torch_device_name(device: Device) -> String {
    match device {
        Device::Cuda(i) => format!("cuda:{i}"),
        _ => "cpu".into(),
    }
}

/// The peers measured beside us: the venv's Python when `--peers`, and whether SBX runs (its
/// JAX is pinned to the CPU, so on a GPU only SB3 runs beside us).
struct Peers {
    py: Option<PathBuf>,
    sbx: bool,
}

impl Peers {
    /// Installs the pinned peers into the project's venv on first use.
    fn set_up(wanted: bool, gpu: bool) -> Result<Self> {
        if !wanted {
            return Ok(Self { py: None, sbx: false });
        }
        let py = python()?;
        ensure_sb3(&py)?;
        if !gpu {
            ensure_python_packages(&py, "sbx, jax", SBX_PIN)?;
        }
        Ok(Self { py: Some(py), sbx: !gpu })
    }

    /// "; SB3 x, ratio y; SBX ..." for a figure of ours `u` against the peers' `sb3` and `sbx`.
    fn ratios(&self, u: f64, sb3: f64, sbx: f64) -> String {
        let mut s = String::new();
        if self.py.is_some() {
            s.push_str(&format!("; SB3 {sb3:.1}, ratio {:.2}x", u / sb3));
        }
        if self.sbx {
            s.push_str(&format!("; SBX {sbx:.1}, ratio {:.2}x", u / sbx));
        }
        s
    }
}

/// What `bench` prints: the JSON object and the table's lines, built side by side.
#[derive(Default)]
struct Report {
    json: serde_json::Map<String, Value>,
    lines: Vec<String>,
}

impl Report {
    fn insert(&mut self, key: String, v: f64) {
        self.json.insert(key, json!(v));
    }

    /// A headline key keeps the first value reported (the first thread count measured).
    fn headline(&mut self, key: &str, v: f64) {
        self.json.entry(key.to_string()).or_insert(json!(v));
    }
}

/// The key suffix of a number format: f32 keeps the keys of earlier reports; bf16 adds one.
fn suffix(precision: Precision) -> String {
    if precision == Precision::F32 {
        String::new()
    } else {
        format!("_{}", precision.name())
    }
}

/// The samples, one per round, of one workload's update rates.
#[derive(Default, Clone)]
struct UpdateSamples {
    /// SAC's updates/s and GFLOP/s, and SAC-MoE's (gathered experts) updates/s and time
    /// ratio to SAC's, per precision in the order of `--precision`.
    sac: Vec<Vec<f64>>,
    gflops: Vec<Vec<f64>>,
    moe: Vec<Vec<f64>>,
    moe_ratio: Vec<Vec<f64>>,
    /// SAC-MoE's (gathered) multiply-adds per update over SAC's: the time ratio an update
    /// would have if every product ran at the same rate and nothing else cost.
    moe_products_ratio: f64,
    /// SAC-MoE with dense experts, f32 only.
    dense: Vec<f64>,
    dense_ratio: Vec<f64>,
    sb3: Vec<f64>,
    sbx: Vec<f64>,
    sb3_moe: Vec<f64>,
}

/// Each round measures SAC, SAC-MoE with both expert dispatches and the peers back to back, so
/// the MoE / SAC time ratio is taken within a round (this VM's speed drifts between rounds) and
/// its median over rounds reported.
fn measure_updates(args: &BenchArgs, peers: &Peers, at: impl Fn(Precision) -> Workload) -> Result<UpdateSamples> {
    let np = args.precision.len();
    let mut s = UpdateSamples {
        sac: vec![vec![]; np],
        gflops: vec![vec![]; np],
        moe: vec![vec![]; np],
        moe_ratio: vec![vec![]; np],
        ..Default::default()
    };
    for _ in 0..args.rounds {
        for (i, &precision) in args.precision.iter().enumerate() {
            let (u, g, sac_macs) = our_updates(at(precision), args.updates, None);
            let (m, _, moe_macs) = our_updates(at(precision), args.updates, Some(Dispatch::Gathered));
            s.moe_products_ratio = moe_macs as f64 / sac_macs as f64;
            s.sac[i].push(u);
            s.gflops[i].push(g);
            s.moe[i].push(m);
            s.moe_ratio[i].push(u / m);
            if precision == Precision::F32 {
                let d = our_updates(at(precision), args.updates, Some(Dispatch::Dense)).0;
                s.dense.push(d);
                s.dense_ratio.push(u / d);
            }
        }
        if let Some(py) = &peers.py {
            let w = at(Precision::F32);
            s.sb3.push(peer_updates(Peer::Sb3, py, w, args.updates, false)?);
            s.sb3_moe.push(peer_updates(Peer::Sb3, py, w, args.updates, true)?);
            if peers.sbx {
                s.sbx.push(peer_updates(Peer::Sbx, py, w, args.updates, false)?);
            }
        }
    }
    Ok(s)
}

/// The update rates of one workload (`obs`, `act`, `threads`) into the report, against the
/// matmul `peak`.
fn report_updates(r: &mut Report, args: &BenchArgs, peers: &Peers, w: Workload, peak: f64, s: UpdateSamples) {
    let (obs, act, threads) = (w.obs, w.act, w.threads);
    let key = format!("obs{obs}_act{act}_{threads}t");
    let (sb3, sbx, sb3_moe) = (median(s.sb3), median(s.sbx), median(s.sb3_moe));
    // The networks', not the number format's: one key for every precision.
    r.insert(format!("sac_moe_gathered_products_ratio_{key}"), s.moe_products_ratio);
    for (i, &precision) in args.precision.iter().enumerate() {
        let sfx = suffix(precision);
        let (u, g) = (median(s.sac[i].clone()), median(s.gflops[i].clone()));
        r.insert(format!("sac_updates_per_s_{key}{sfx}"), u);
        r.insert(format!("update_gflops_{key}{sfx}"), g);
        r.insert(format!("update_peak_fraction_{key}{sfx}"), g / peak);
        // What no implementation on these products can pass: the update's products alone, run
        // at the f32 peak (`peak / (GFLOP per update)`).
        let bound = peak * u / g;
        r.insert(format!("f32_products_bound_updates_per_s_{key}"), bound);
        r.headline(&format!("sac_updates_per_s{sfx}"), u);
        r.headline(&format!("update_gflops{sfx}"), g);
        r.lines.push(format!(
            "SAC updates/s, obs {obs} act {act} [256, 256] batch 256, {threads} thread(s), {}: {u:.1} ({g:.1} GFLOP/s, {:.0}% of the f32 peak; its products alone at that peak: {bound:.0}/s){}",
            precision.name(),
            100.0 * g / peak,
            peers.ratios(u, sb3, sbx)
        ));
        let (m, ratio) = (median(s.moe[i].clone()), median(s.moe_ratio[i].clone()));
        r.insert(format!("sac_moe_gathered_updates_per_s_{key}{sfx}"), m);
        r.insert(format!("sac_moe_gathered_time_ratio_{key}{sfx}"), ratio);
        r.headline(&format!("sac_moe_updates_per_s{sfx}"), m);
        let vs_sb3 = if peers.py.is_some() {
            format!("; SB3 with the same MoE actor in PyTorch {sb3_moe:.1}, ratio {:.2}x", m / sb3_moe)
        } else {
            String::new()
        };
        r.lines.push(format!(
            "SAC-MoE updates/s (gathered experts), obs {obs} act {act}, {threads} thread(s), {}: {m:.1} ({ratio:.2}x the SAC update's time, median over rounds; its products are {:.2}x SAC's){vs_sb3}",
            precision.name(),
            s.moe_products_ratio
        ));
    }
    if !s.dense.is_empty() {
        let (d, ratio) = (median(s.dense), median(s.dense_ratio));
        r.insert(format!("sac_moe_dense_updates_per_s_{key}"), d);
        r.insert(format!("sac_moe_dense_time_ratio_{key}"), ratio);
        r.lines.push(format!(
            "SAC-MoE updates/s (dense experts), obs {obs} act {act}, {threads} thread(s), f32: {d:.1} ({ratio:.2}x the SAC update's time)"
        ));
    }
    if peers.py.is_some() {
        r.insert(format!("sb3_updates_per_s_{key}"), sb3);
        r.headline("sb3_updates_per_s", sb3);
        if peers.sbx {
            // The headline keys: the first thread count measured (1 by default).
            r.headline(&format!("sbx_updates_per_s_obs{obs}"), sbx);
            r.insert(format!("sbx_updates_per_s_{key}"), sbx);
        }
        r.insert(format!("sb3_moe_updates_per_s_{key}"), sb3_moe);
        r.headline("sb3_moe_updates_per_s", sb3_moe);
    }
}

/// Training steps/s on Pendulum, ours in each precision and the peers', median over rounds,
/// into the report.
fn bench_training(r: &mut Report, args: &BenchArgs, peers: &Peers, threads: usize, device: Device) -> Result<()> {
    let np = args.precision.len();
    let (mut ours, mut theirs, mut sbx) = (vec![vec![]; np], vec![], vec![]);
    for _ in 0..args.rounds {
        for (i, &precision) in args.precision.iter().enumerate() {
            ours[i].push(our_train(threads, args.train_steps, precision, args.kernels, device)?);
        }
        if let Some(py) = &peers.py {
            let a =
                ["train", "--threads", &threads.to_string(), "--n", &args.train_steps.to_string()].map(String::from);
            let on = [&a[..], &["--device".to_string(), torch_device_name(device)]].concat();
            theirs.push(peer(Peer::Sb3, py, &on)?["train_steps_per_s"].as_f64().unwrap_or(f64::NAN));
            if peers.sbx {
                sbx.push(peer(Peer::Sbx, py, &a)?["train_steps_per_s"].as_f64().unwrap_or(f64::NAN));
            }
        }
    }
    let (sb3, sbx) = (median(theirs), median(sbx));
    if peers.py.is_some() {
        r.insert(format!("sb3_train_steps_per_s_{threads}t"), sb3);
        r.headline("sb3_train_steps_per_s", sb3);
    }
    if peers.sbx {
        r.insert(format!("sbx_train_steps_per_s_{threads}t"), sbx);
        r.headline("sbx_train_steps_per_s", sbx);
    }
    for (i, &precision) in args.precision.iter().enumerate() {
        let sfx = suffix(precision);
        let u = median(ours[i].clone());
        r.insert(format!("sac_train_steps_per_s_{threads}t{sfx}"), u);
        r.headline(&format!("sac_train_steps_per_s{sfx}"), u);
        r.lines.push(format!(
            "SAC training steps/s on Pendulum (env step + update), {threads} thread(s), {}: {u:.1}{}",
            precision.name(),
            peers.ratios(u, sb3, sbx)
        ));
    }
    Ok(())
}

pub fn run(mut args: BenchArgs) -> Result<ExitCode> {
    let device = parse_device(&args.device)?;
    // `auto` is measured as what training takes here; each format once.
    let mut formats = Vec::new();
    for p in args.precision.iter().map(|&p| sacmoe_agent::device::resolve_precision(p, device)) {
        if !formats.contains(&p) {
            formats.push(p);
        }
    }
    args.precision = formats;
    for &precision in &args.precision {
        sacmoe_agent::device::check_precision(precision, device)?;
    }
    for &threads in &args.threads {
        crate::limits::parallel("--threads", threads)?;
    }
    if args.breakdown {
        if device != Device::Cpu {
            bail!("bench --breakdown times the phases of an update on the CPU only (a GPU runs them asynchronously): leave out --device");
        }
        return breakdown(&args);
    }
    let gpu = device != Device::Cpu;
    let peers = Peers::set_up(args.peers, gpu)?;
    let mut r = Report::default();
    r.json.insert("device".into(), json!(torch_device_name(device)));
    let path = KernelPath::resolve(args.kernels, device);
    r.json.insert("kernels".into(), json!(path.name()));
    for &threads in &args.threads {
        // The peak the updates are measured against: a 2048^3 product through the path our
        // products take.
        let peak = product_gflops(threads, device, 2048, path);
        r.insert(format!("matmul_peak_gflops_{threads}t"), peak);
        r.headline("matmul_peak_gflops", peak);
        let on = if gpu { format!(" on {}", torch_device_name(device)) } else { String::new() };
        let mut line = format!("f32 matmul peak{on}, {threads} thread(s): {peak:.1} GFLOP/s");
        if !gpu {
            // The f32 paths of this libtorch side by side, at the peak's size and at the
            // networks' (256^3: a 256-wide layer on a batch of 256).
            let mut beside = Vec::new();
            for other in KernelPath::ALL {
                let (big, small) =
                    (product_gflops(threads, device, 2048, other), product_gflops(threads, device, 256, other));
                r.insert(format!("{}_f32_peak_gflops_{threads}t", other.name()), big);
                r.insert(format!("{}_f32_256_gflops_{threads}t", other.name()), small);
                let used = if other == path { ", the path our products take" } else { "" };
                beside.push(format!("{} {big:.1}, at 256^3 {small:.1}{used}", other.name()));
            }
            line.push_str(&format!(" ({})", beside.join("; ")));
        }
        r.lines.push(line);
        for &(obs, act) in SIZES {
            let at = |precision| Workload { obs, act, threads, precision, kernels: args.kernels, device };
            let samples = measure_updates(&args, &peers, at)?;
            report_updates(&mut r, &args, &peers, at(Precision::F32), peak, samples);
        }
        bench_training(&mut r, &args, &peers, threads, device)?;
    }
    if let Some(m) = peak_rss_mib() {
        r.insert("peak_rss_mib".into(), m);
        r.lines.push(format!("peak resident memory of the sacmoe process: {m:.0} MiB"));
    }
    if args.json {
        println!("{}", Value::Object(r.json));
    } else {
        for l in r.lines {
            println!("{l}");
        }
    }
    Ok(ExitCode::SUCCESS)
}
