//! Checkpoint files: every network, the targets, log_alpha, the Adam moments, step counters,
//! RNG states, the resolved config and a format version, in one file written atomically.
//!
//! Layout (little endian): magic `SACMOECK`, u32 format version, u64 header length, the header
//! as JSON, u64 array count, then per array: u64 name length, name, u64 length, f32 values;
//! finally a CRC-32 of all preceding bytes. A torn, truncated or foreign file is reported as
//! such, never half-loaded.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::params::tensor_to_vec;
use crate::sac::Sac;

const MAGIC: &[u8; 8] = b"SACMOECK";
pub const FORMAT_VERSION: u32 = 1;

#[derive(Debug, Error)]
pub enum CheckpointError {
    #[error("cannot read checkpoint {path}: {err}")]
    Read { path: String, err: std::io::Error },
    #[error("cannot write checkpoint {path}: {err}")]
    Write { path: String, err: std::io::Error },
    #[error(
        "checkpoint {path} is not a sacmoe checkpoint (wrong magic bytes); pass a run folder written by `sacmoe train`"
    )]
    NotACheckpoint { path: String },
    #[error("checkpoint {path} is truncated or corrupted ({reason}); use an earlier copy or retrain")]
    Corrupt { path: String, reason: String },
    #[error("checkpoint {path} has format version {found}; this sacmoe (v{}) reads version {FORMAT_VERSION}", env!("CARGO_PKG_VERSION"))]
    Version { path: String, found: u32 },
    #[error("checkpoint {path} does not fit this network: {reason}")]
    Mismatch { path: String, reason: String },
}

/// The JSON header of a checkpoint.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Header {
    pub format_version: u32,
    pub sacmoe_version: String,
    /// The resolved configuration, as TOML.
    pub config: String,
    pub obs_dim: usize,
    pub act_dim: usize,
    pub n_updates: u64,
    /// Adam step counts: actor, critic, log_alpha.
    pub adam_steps: [u64; 3],
    /// The training loop's state (counters, RNGs, environment, logs), for resuming.
    pub trainer: serde_json::Value,
}

pub struct Checkpoint {
    pub header: Header,
    pub arrays: BTreeMap<String, Vec<f32>>,
}

impl Checkpoint {
    pub fn from_agent(sac: &Sac, config_toml: String, trainer: serde_json::Value) -> Self {
        let mut arrays = BTreeMap::new();
        let mut put = |name: &str, t: &tch::Tensor| {
            arrays.insert(name.to_string(), tensor_to_vec(t));
        };
        put("actor", sac.actor.params().flat());
        put("critic", sac.critic.params.flat());
        put("critic_target", sac.critic_target.flat());
        put("log_alpha", sac.log_alpha.flat());
        for (name, opt) in [("actor", &sac.actor_opt), ("critic", &sac.critic_opt), ("log_alpha", &sac.alpha_opt)] {
            put(&format!("adam.{name}.exp_avg"), &opt.exp_avg);
            put(&format!("adam.{name}.exp_avg_sq"), &opt.exp_avg_sq);
        }
        Self {
            header: Header {
                format_version: FORMAT_VERSION,
                sacmoe_version: env!("CARGO_PKG_VERSION").into(),
                config: config_toml,
                obs_dim: sac.obs_dim,
                act_dim: sac.act_dim,
                n_updates: sac.n_updates,
                adam_steps: [sac.actor_opt.step, sac.critic_opt.step, sac.alpha_opt.step],
                trainer,
            },
            arrays,
        }
    }

    /// The first array holding a NaN or an infinity (the networks of a diverged run), if any.
    pub fn non_finite(&self) -> Option<&str> {
        self.arrays.iter().find(|(_, v)| v.iter().any(|x| !x.is_finite())).map(|(name, _)| name.as_str())
    }

    /// Loads every array into `sac` (built from the same config), checking sizes.
    pub fn restore_agent(&self, sac: &mut Sac, path: &Path) -> Result<(), CheckpointError> {
        let mismatch = |reason: String| CheckpointError::Mismatch { path: path.display().to_string(), reason };
        if (self.header.obs_dim, self.header.act_dim) != (sac.obs_dim, sac.act_dim) {
            return Err(mismatch(format!(
                "observation/action dims {}/{}, the environment has {}/{}",
                self.header.obs_dim, self.header.act_dim, sac.obs_dim, sac.act_dim
            )));
        }
        let get = |name: &str| self.arrays.get(name).ok_or_else(|| mismatch(format!("array {name} is missing")));
        let load = |store: &crate::params::ParamStore, name: &str| -> Result<(), CheckpointError> {
            store.load(get(name)?).map_err(|e| mismatch(format!("{name}: {e}")))
        };
        load(sac.actor.params(), "actor")?;
        load(&sac.critic.params, "critic")?;
        load(&sac.critic_target, "critic_target")?;
        load(&sac.log_alpha, "log_alpha")?;
        let steps = self.header.adam_steps;
        for (i, (name, opt)) in
            [("actor", &mut sac.actor_opt), ("critic", &mut sac.critic_opt), ("log_alpha", &mut sac.alpha_opt)]
                .into_iter()
                .enumerate()
        {
            for (suffix, t) in [("exp_avg", &opt.exp_avg), ("exp_avg_sq", &opt.exp_avg_sq)] {
                let key = format!("adam.{name}.{suffix}");
                let v = get(&key)?;
                if v.len() != t.numel() {
                    return Err(mismatch(format!("{key}: {} values, expected {}", v.len(), t.numel())));
                }
                tch::no_grad(|| {
                    t.shallow_clone().copy_(&tch::Tensor::from_slice(v).to_kind(t.kind()).to_device(t.device()))
                });
            }
            opt.step = steps[i];
        }
        sac.n_updates = self.header.n_updates;
        Ok(())
    }

    pub fn to_bytes(&self) -> Vec<u8> {
        let header = serde_json::to_vec(&self.header).unwrap_or_default();
        let mut out = Vec::with_capacity(header.len() + self.arrays.values().map(|v| v.len() * 4 + 64).sum::<usize>());
        out.extend_from_slice(MAGIC);
        out.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
        out.extend_from_slice(&(header.len() as u64).to_le_bytes());
        out.extend_from_slice(&header);
        out.extend_from_slice(&(self.arrays.len() as u64).to_le_bytes());
        for (name, values) in &self.arrays {
            out.extend_from_slice(&(name.len() as u64).to_le_bytes());
            out.extend_from_slice(name.as_bytes());
            out.extend_from_slice(&(values.len() as u64).to_le_bytes());
            for v in values {
                out.extend_from_slice(&v.to_le_bytes());
            }
        }
        let crc = crc32fast::hash(&out);
        out.extend_from_slice(&crc.to_le_bytes());
        out
    }

    pub fn save(&self, path: &Path) -> Result<(), CheckpointError> {
        sacmoe_core::logs::write_atomic(path, &self.to_bytes())
            .map_err(|err| CheckpointError::Write { path: path.display().to_string(), err })
    }

    pub fn load(path: &Path) -> Result<Self, CheckpointError> {
        let p = path.display().to_string();
        let bytes = std::fs::read(path).map_err(|err| CheckpointError::Read { path: p.clone(), err })?;
        Self::from_bytes(&bytes, &p)
    }

    pub fn from_bytes(bytes: &[u8], path: &str) -> Result<Self, CheckpointError> {
        let corrupt = |reason: &str| CheckpointError::Corrupt { path: path.into(), reason: reason.into() };
        if bytes.len() < 8 || &bytes[..8] != MAGIC {
            return Err(CheckpointError::NotACheckpoint { path: path.into() });
        }
        if bytes.len() < 8 + 4 + 8 + 8 + 4 {
            return Err(corrupt("file too short"));
        }
        let version = u32::from_le_bytes(bytes[8..12].try_into().expect("4 bytes"));
        let (body, crc) = bytes.split_at(bytes.len() - 4);
        if crc32fast::hash(body).to_le_bytes() != crc {
            // A different version may checksum differently; report the version first if so.
            if version != FORMAT_VERSION {
                return Err(CheckpointError::Version { path: path.into(), found: version });
            }
            return Err(corrupt("checksum mismatch"));
        }
        if version != FORMAT_VERSION {
            return Err(CheckpointError::Version { path: path.into(), found: version });
        }
        let mut r = Reader { bytes: &body[12..] };
        let hlen = r.u64().ok_or_else(|| corrupt("no header length"))? as usize;
        let header_bytes = r.take(hlen).ok_or_else(|| corrupt("header cut short"))?;
        let header: Header = serde_json::from_slice(header_bytes).map_err(|e| corrupt(&format!("bad header: {e}")))?;
        let n = r.u64().ok_or_else(|| corrupt("no array count"))?;
        let mut arrays = BTreeMap::new();
        for _ in 0..n {
            let nlen = r.u64().ok_or_else(|| corrupt("array name cut short"))? as usize;
            let name = String::from_utf8(r.take(nlen).ok_or_else(|| corrupt("array name cut short"))?.to_vec())
                .map_err(|_| corrupt("array name is not UTF-8"))?;
            let len = r.u64().ok_or_else(|| corrupt("array length cut short"))? as usize;
            let raw = r
                .take(len.checked_mul(4).ok_or_else(|| corrupt("array too long"))?)
                .ok_or_else(|| corrupt("array cut short"))?;
            arrays.insert(
                name,
                raw.chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes"))).collect(),
            );
        }
        if !r.bytes.is_empty() {
            return Err(corrupt("trailing bytes"));
        }
        Ok(Self { header, arrays })
    }
}

struct Reader<'a> {
    bytes: &'a [u8],
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> Option<&'a [u8]> {
        if self.bytes.len() < n {
            return None;
        }
        let (a, b) = self.bytes.split_at(n);
        self.bytes = b;
        Some(a)
    }
    fn u64(&mut self) -> Option<u64> {
        self.take(8).map(|b| u64::from_le_bytes(b.try_into().expect("8 bytes")))
    }
}
