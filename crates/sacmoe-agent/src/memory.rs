//! How much memory a run needs, checked against the machine before anything is allocated, so
//! that an absurd size (`sac.buffer_size = 1e11`, `sac.actor_hidden = [1e10]`) is a message
//! naming the key and the bytes instead of an abort on a failed allocation.

use sacmoe_core::config::RawConfig;

/// The main consumers of a run's memory, in bytes (estimates, on the high side).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MemoryNeed {
    /// The replay buffer's preallocated rows, twice: a checkpoint serialises it into one buffer.
    pub replay: f64,
    /// Parameters, gradients and Adam moments of the actor and critics, and the target critics.
    pub networks: f64,
    /// Activations of one gradient step (forward and backward of actor and critics).
    pub batch: f64,
    /// The outcomes the final evaluation keeps (`train.eval_episodes` of them).
    pub eval: f64,
}

impl MemoryNeed {
    pub fn total(&self) -> f64 {
        self.replay + self.networks + self.batch + self.eval
    }
}

/// Bytes an evaluation keeps per episode: its outcome with a handful of named metrics and its
/// entries in the summary (on the high side).
pub const EPISODE_BYTES: f64 = 512.0;

fn mlp_params(input: usize, hidden: &[usize], output: usize) -> f64 {
    let mut widths = vec![input as f64];
    widths.extend(hidden.iter().map(|&h| h as f64));
    widths.push(output as f64);
    widths.windows(2).map(|w| (w[0] + 1.0) * w[1]).sum()
}

/// The estimate for a run of `cfg` on an environment with these observation and action sizes.
pub fn estimate(cfg: &RawConfig, obs: usize, act: usize) -> MemoryNeed {
    let s = &cfg.sac;
    let capacity = s.buffer_size.min(cfg.train.steps.max(1)) as f64;
    // obs, next_obs, action, reward as f32; two flags as bytes.
    let row = ((2 * obs + act + 1) * 4 + 2) as f64;
    let replay = 2.0 * capacity * row;
    let critic = 2.0 * mlp_params(obs + act, &s.critic_hidden, 1);
    let (actor, actor_width) = if cfg.algo.is_moe() {
        let m = &cfg.moe;
        let td = (m.tokens * m.token_dim) as f64;
        let params = mlp_params(obs, &m.encoder_hidden, m.tokens * m.token_dim)
            + (m.tokens * (m.token_dim + 1) * m.experts) as f64
            + m.experts as f64 * (mlp_params(m.token_dim, &[m.expert_hidden], m.token_dim))
            + (td + 1.0) * (2 * act) as f64;
        let width = m.encoder_hidden.iter().sum::<usize>() as f64
            + td * 4.0
            + (m.tokens * m.top_k * m.expert_hidden) as f64
            + (m.tokens * m.experts) as f64 * 2.0;
        (params, width)
    } else {
        (mlp_params(obs, &s.actor_hidden, 2 * act), s.actor_hidden.iter().sum::<usize>() as f64)
    };
    // f32 values: actor with gradient and two Adam moments; critics the same plus targets.
    let networks = 4.0 * (4.0 * actor + 5.0 * critic);
    let critic_width = 2.0 * s.critic_hidden.iter().sum::<usize>() as f64;
    // Forward and backward of the actor and the critics (online and target), with slack for
    // the element-wise temporaries.
    let batch = 4.0 * 8.0 * s.batch_size as f64 * (actor_width + 2.0 * critic_width + (obs + act) as f64);
    let eval = cfg.train.eval_episodes as f64 * EPISODE_BYTES;
    MemoryNeed { replay, networks, batch, eval }
}

/// An error message when `need` bytes (for `what`, from `flag` given as `given`) do not fit in
/// the memory the machine has now; `Ok` where the available memory is unknown.
pub fn check_count(flag: &str, given: impl std::fmt::Display, need: f64, what: &str) -> Result<(), String> {
    match available_bytes() {
        Some(available) if need > available => Err(format!(
            "{flag} {given}: {what} would take about {} of memory, but the machine has {} available: lower {flag}",
            human(need),
            human(available)
        )),
        _ => Ok(()),
    }
}

/// Memory the OS can give this process now (`MemAvailable`), in bytes; `None` where unknown.
pub fn available_bytes() -> Option<f64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let kib: f64 = text
        .lines()
        .find_map(|l| l.strip_prefix("MemAvailable:"))?
        .trim()
        .trim_end_matches("kB")
        .trim()
        .parse()
        .ok()?;
    Some(kib * 1024.0)
}

/// Bytes as "3.2 GiB".
pub fn human(bytes: f64) -> String {
    const UNITS: [&str; 6] = ["B", "KiB", "MiB", "GiB", "TiB", "PiB"];
    let mut v = bytes;
    let mut i = 0;
    while v >= 1024.0 && i + 1 < UNITS.len() {
        v /= 1024.0;
        i += 1;
    }
    if i == 0 {
        format!("{v:.0} B")
    } else {
        format!("{v:.1} {}", UNITS[i])
    }
}

/// An error message when the run cannot fit in `available` bytes: it names the largest
/// consumer's config key and the bytes. `on_gpu`: the networks and batch live on the device.
pub fn check(cfg: &RawConfig, obs: usize, act: usize, available: f64, on_gpu: bool) -> Result<(), String> {
    let need = estimate(cfg, obs, act);
    let host = if on_gpu { need.replay + need.eval } else { need.total() };
    if host <= available {
        return Ok(());
    }
    let s = &cfg.sac;
    let capacity = s.buffer_size.min(cfg.train.steps.max(1));
    // On a GPU only the replay buffer and the evaluation's outcomes stay on the host.
    let largest = if on_gpu { need.replay } else { need.replay.max(need.networks).max(need.batch) };
    let (key, what) = if need.eval > largest {
        (
            "train.eval_episodes",
            format!("the outcomes of {} evaluation episodes ({})", cfg.train.eval_episodes, human(need.eval)),
        )
    } else if need.replay >= largest {
        (
            "sac.buffer_size",
            format!(
                "a replay buffer of {capacity} transitions ({} with the copy a checkpoint writes)",
                human(need.replay)
            ),
        )
    } else if need.networks >= need.batch {
        let key = if cfg.algo.is_moe() { "sac.critic_hidden / moe.*" } else { "sac.actor_hidden / sac.critic_hidden" };
        (key, format!("networks with their gradients and Adam moments ({})", human(need.networks)))
    } else {
        // The batch's activations grow with its size and with the widest layer: name the larger.
        let max = |w: &[usize]| w.iter().copied().max().unwrap_or(0);
        let m = &cfg.moe;
        let mut layers = vec![("sac.critic_hidden", max(&s.critic_hidden))];
        if cfg.algo.is_moe() {
            // The MoE actor's widest activations: the encoder, and the tokens through the
            // router and the chosen experts.
            layers.push(("moe.encoder_hidden", max(&m.encoder_hidden)));
            let tokens =
                m.tokens.saturating_mul(m.token_dim.max(m.top_k.saturating_mul(m.expert_hidden)).max(m.experts));
            layers.push(("moe.tokens / moe.token_dim / moe.expert_hidden / moe.experts", tokens));
        } else {
            layers.push(("sac.actor_hidden", max(&s.actor_hidden)));
        }
        let widest = layers.into_iter().max_by_key(|&(_, w)| w).unwrap_or(("sac.critic_hidden", 0));
        let what = format!(
            "the activations of a batch of {} through layers up to {} wide ({})",
            s.batch_size,
            widest.1,
            human(need.batch)
        );
        (if widest.1 > s.batch_size { widest.0 } else { "sac.batch_size" }, what)
    };
    Err(format!(
        "this run needs about {} of memory, mostly {what}, but the machine has {} available: lower {key}",
        human(host),
        human(available)
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn replay_bytes_by_hand() {
        let mut cfg = RawConfig::default();
        cfg.train.steps = 1000;
        cfg.sac.buffer_size = 500;
        // Pendulum: obs 3, act 1 -> (6 + 1 + 1) * 4 + 2 = 34 bytes a row, twice.
        assert_eq!(estimate(&cfg, 3, 1).replay, 2.0 * 500.0 * 34.0);
        // The buffer never holds more than the run's steps.
        cfg.sac.buffer_size = 100_000_000_000;
        assert_eq!(estimate(&cfg, 3, 1).replay, 2.0 * 1000.0 * 34.0);
    }

    #[test]
    fn the_largest_consumer_is_named() {
        let mut cfg = RawConfig::default();
        cfg.train.steps = 100_000_000_000;
        cfg.sac.buffer_size = 100_000_000_000;
        let err = check(&cfg, 3, 1, 16e9, false).unwrap_err();
        assert!(err.contains("lower sac.buffer_size") && err.contains("TiB"), "{err}");
        let mut cfg = RawConfig::default();
        cfg.sac.actor_hidden = vec![10_000_000_000];
        let err = check(&cfg, 3, 1, 16e9, false).unwrap_err();
        assert!(err.contains("sac.actor_hidden"), "{err}");
        let mut cfg = RawConfig::default();
        cfg.sac.batch_size = 1_000_000_000;
        cfg.sac.buffer_size = 1_000_000_000;
        cfg.train.steps = 1000;
        let err = check(&cfg, 3, 1, 16e9, false).unwrap_err();
        assert!(err.contains("lower sac.batch_size"), "{err}");
        assert!(check(&RawConfig::default(), 294, 2, 16e9, false).is_ok());
        // An oversized MoE actor names its own keys, not the batch.
        let mut cfg = RawConfig { algo: sacmoe_core::config::Algo::SacMoe, ..Default::default() };
        cfg.moe.tokens = 10_000_000;
        let err = check(&cfg, 3, 1, 16e9, false).unwrap_err();
        assert!(err.contains("lower moe.tokens"), "{err}");
        // The final evaluation keeps every episode: a huge count is refused before training.
        let mut cfg = RawConfig::default();
        cfg.train.eval_episodes = 1_000_000_000;
        let err = check(&cfg, 3, 1, 16e9, false).unwrap_err();
        assert!(err.contains("lower train.eval_episodes") && err.contains("GiB"), "{err}");
    }
}
