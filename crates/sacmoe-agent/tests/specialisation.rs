//! The positive control of the router analysis (docs/results/router/README.md): a
//! task where a working MoE routes by mode, so the measurement `sacmoe analyze` makes must
//! find the mode in the routing there, and must not find it in a router that is broken.
//!
//! The task is a contextual bandit: the observation carries the mode m = +-1 (and three
//! features of noise), the two modes need opposite actions (the reward is -|a - m a*|^2), each
//! episode is one step. SAC-MoE is trained on it from fresh uniform-action batches; its
//! routing of held-out states is counted as the paper's figure counts it (each state's expert
//! with the most routing weight) and I(expert; mode) is computed from the counts.

#![allow(clippy::unwrap_used)]

use rand::Rng as _;
use tch::Device;

use sacmoe_agent::policy::Policy;
use sacmoe_agent::specialisation::{mode_dependence, state_mixes, Count, ModeTable};
use sacmoe_agent::update::DeviceBatch;
use sacmoe_agent::Sac;
use sacmoe_core::config::{Algo, MoeConfig, RawConfig};
use sacmoe_core::replay::Batch;
use sacmoe_core::seed::{stream, Rng};

const OBS: usize = 4;
const TARGET: [f32; 2] = [0.8, -0.6];

fn observation(rng: &mut Rng) -> (f32, [f32; OBS]) {
    let m = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
    (m, [m, rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)])
}

/// A batch of one-step episodes with uniform actions in [-1, 1]^2.
fn batch(rng: &mut Rng, n: usize) -> Batch {
    let mut b = Batch { terminated: vec![1.0; n], ..Batch::default() };
    for _ in 0..n {
        let (m, o) = observation(rng);
        let a = [rng.random_range(-1.0f32..1.0), rng.random_range(-1.0f32..1.0)];
        let r = -(0..2).map(|j| (a[j] - m * TARGET[j]).powi(2)).sum::<f32>();
        b.obs.extend(o);
        b.next_obs.extend(o);
        b.actions.extend(a);
        b.rewards.push(r);
        b.modes.push(Some(m));
    }
    b
}

/// How a training run goes: a working router, or one whose weights and bias are zeroed after
/// every update (its logits equal for every expert: the routing noise decides alone).
#[derive(Clone, Copy, PartialEq)]
enum Router {
    Working,
    NoiseOnly,
}

/// Trains SAC-MoE on the bandit for `updates` gradient steps; returns I(expert; mode) in bits
/// of its clean routing on 2000 held-out states, the mean reward of its deterministic actions
/// there, and I(expert; mode) of the trained network with its router as initialised (what
/// `sacmoe analyze` reports as `untrained_router`: what the router learned, beyond what the
/// trained tokens carry).
fn train(router: Router, updates: usize, seed: u64) -> (f64, f64, f64) {
    let (trained, reward, untrained, _) = train_with(router, updates, seed, |_| {});
    (trained, reward, untrained)
}

/// [`train`] with the MoE's config changed by `change`; also returns each mode's mix of
/// states' top-1 experts (mode -1, then +1).
fn train_with(
    router: Router,
    updates: usize,
    seed: u64,
    change: impl Fn(&mut MoeConfig),
) -> (f64, f64, f64, [Vec<f64>; 2]) {
    sacmoe_agent::device::set_threads(1);
    let mut raw = RawConfig { algo: Algo::SacMoe, ..RawConfig::default() };
    raw.sac.critic_hidden = vec![64, 64];
    raw.sac.batch_size = 128;
    raw.sac.learning_rate = 1e-3;
    raw.moe = MoeConfig {
        tokens: 4,
        token_dim: 8,
        experts: 4,
        top_k: 2,
        expert_hidden: 16,
        encoder_hidden: vec![32],
        ..MoeConfig::default()
    };
    change(&mut raw.moe);
    let mut sac = Sac::from_config(OBS, 2, &raw, &mut stream(seed, "init"), Device::Cpu);
    let (mut data, mut noise) = (stream(seed, "data"), stream(seed, "update"));
    let zero_router = |sac: &Sac| {
        if let Policy::Moe(m) = &sac.actor {
            tch::no_grad(|| m.router_params().iter().for_each(|p| drop(p.shallow_clone().zero_())));
        }
    };
    if router == Router::NoiseOnly {
        zero_router(&sac);
    }
    for _ in 0..updates {
        let b = DeviceBatch::new(&batch(&mut data, 128), &sac);
        sac.update(&b, &mut noise);
        if router == Router::NoiseOnly {
            zero_router(&sac);
        }
    }
    let mut held = stream(seed, "held-out");
    let states: Vec<(f32, [f32; OBS])> = (0..2000).map(|_| observation(&mut held)).collect();
    let flat: Vec<f32> = states.iter().flat_map(|s| s.1).collect();
    let table_of = |sac: &Sac| {
        let mixes = state_mixes(&sac.routing(&flat).unwrap(), Count::StateTop1);
        let mut table = ModeTable::new();
        for ((m, _), mix) in states.iter().zip(&mixes) {
            let row = table.entry(*m as i64).or_insert_with(|| vec![0.0; 4]);
            row.iter_mut().zip(mix).for_each(|(x, y)| *x += y);
        }
        table
    };
    let mode_information = |sac: &Sac| mode_dependence(&table_of(sac)).unwrap().mutual_information_bits;
    let trained = mode_information(&sac);
    let table = table_of(&sac);
    let share = |row: &Vec<f64>| row.iter().map(|x| x / row.iter().sum::<f64>()).collect::<Vec<f64>>();
    let mixes = [share(&table[&-1]), share(&table[&1])];
    let acts = sac.act_batch(&flat);
    let reward = states
        .iter()
        .enumerate()
        .map(|(i, (m, _))| -(0..2).map(|j| (acts[2 * i + j] - m * TARGET[j]).powi(2)).sum::<f32>() as f64)
        .sum::<f64>()
        / states.len() as f64;
    let fresh = Sac::from_config(OBS, 2, &raw, &mut stream(seed, "init"), Device::Cpu);
    for name in ["router.weight", "router.bias"] {
        sac.actor.params().set(name, fresh.actor.params().by_name(name).unwrap()).unwrap();
    }
    (trained, reward, mode_information(&sac), mixes)
}

#[test]
fn a_working_router_routes_by_mode_and_a_noise_only_router_does_not() {
    // Measured when the threshold was set (3 seeds, 400 updates): working 0.85-1.0 bits (the
    // same networks at initialisation 0.0-0.24), noise-only 0.000.
    for seed in 0..3 {
        let (initial, _, _) = train(Router::Working, 0, seed);
        let (working, reward, untrained_router) = train(Router::Working, 400, seed);
        let (broken, broken_reward, _) = train(Router::NoiseOnly, 400, seed);
        eprintln!(
            "seed {seed}: I(expert; mode) initial {initial:.3} bits, working {working:.3} (reward {reward:.3}; with its \
             router as initialised {untrained_router:.3}), noise-only {broken:.3} ({broken_reward:.3})"
        );
        assert!(reward > -0.15, "seed {seed}: the task is learned: mean reward {reward}");
        assert!(working > 0.7, "seed {seed}: a working router splits the modes: I(expert; mode) = {working} bits");
        assert!(working > initial + 0.3, "seed {seed}: by learning, not by its start ({initial} bits)");
        assert!(broken < 0.05, "seed {seed}: a noise-only router cannot: {broken} bits");
    }
}

/// `moe.router_mode_loss` [ours] trains the router on the true mode. A router started at zero
/// with k = 1 and no load loss gets no gradient at all (its one weight is always 1), so without
/// the mode loss it routes every state to expert 0 (equal logits) and I(expert; mode) stays 0;
/// with it, each mode's states go to the expert its cut gives (mode -1, below the cut 0, to
/// expert 0; +1 to expert 1).
#[test]
fn the_router_mode_loss_sends_each_mode_to_its_expert() {
    let still = |m: &mut MoeConfig| {
        m.top_k = 1;
        m.lambda_load = 0.0;
        m.router_init_scale = 0.0;
    };
    for seed in 0..2 {
        let (without, _, _, _) = train_with(Router::Working, 300, seed, still);
        let (with, reward, _, [low, high]) = train_with(Router::Working, 300, seed, |m| {
            still(m);
            m.router_mode_loss = 1.0;
            m.router_mode_cuts = vec![0.0];
        });
        eprintln!(
            "seed {seed}: I(expert; mode) without the mode loss {without:.3} bits, with it {with:.3} (reward \
             {reward:.3}); mixes {low:.2?} / {high:.2?}"
        );
        assert_eq!(without, 0.0, "seed {seed}: a router with no gradient stays at zero");
        assert!(with > 0.9, "seed {seed}: the mode loss splits the modes: {with} bits");
        assert!(low[0] > 0.95 && high[1] > 0.95, "seed {seed}: each mode to its cut's expert: {low:?} / {high:?}");
        assert!(reward > -0.15, "seed {seed}: and the task is still learned: {reward}");
    }
}
