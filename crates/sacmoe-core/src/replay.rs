//! The replay buffer: preallocated ring storage of transitions, with `terminated` and
//! `truncated` kept apart all the way (only termination stops bootstrapping) and the true final
//! observation of a truncated episode stored as `next_obs`. Sampling is uniform with replacement
//! from a caller-supplied generator, so it is seeded and resumable.
//!
//! Each transition may carry the mode (friction) the environment reported after its step, for
//! training signals that use the true mode (`moe.router_mode_loss`, design §3); NaN where none
//! was reported. It is never part of what the networks read.
//!
//! File format (little endian): magic `SACMOERB`, u32 version, u64 obs_dim, act_dim, capacity,
//! len, pos, then the `len` stored rows oldest first (obs, action, reward, next_obs as f32, then
//! in version 2 the mode as f32, then one byte of flags), then a CRC-32 of everything before it.
//! Version 1 files (no mode) are read with every mode NaN.

use std::io::Read;
use std::path::Path;

use rand::Rng as _;
use thiserror::Error;

use crate::seed::Rng;

const MAGIC: &[u8; 8] = b"SACMOERB";
const VERSION: u32 = 2;

#[derive(Debug, Error)]
pub enum ReplayError {
    #[error(
        "transition has obs {obs}, action {act}, next_obs {next}; the buffer expects obs {obs_dim}, action {act_dim}"
    )]
    Shape { obs: usize, act: usize, next: usize, obs_dim: usize, act_dim: usize },
    #[error("cannot sample from an empty replay buffer")]
    Empty,
    #[error("replay buffer file {path}: {reason}")]
    Corrupt { path: String, reason: String },
    #[error("cannot read replay buffer file {path}: {err}")]
    Read { path: String, err: std::io::Error },
    #[error("cannot write replay buffer file {path}: {err}")]
    Write { path: String, err: std::io::Error },
}

/// A sampled minibatch, row-major: `obs` is `[batch, obs_dim]`, and so on.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Batch {
    pub obs: Vec<f32>,
    pub actions: Vec<f32>,
    pub rewards: Vec<f32>,
    pub next_obs: Vec<f32>,
    /// 1.0 where the episode terminated after this transition (no bootstrap), else 0.0.
    pub terminated: Vec<f32>,
    /// The mode reported after each transition's step, where one was.
    pub modes: Vec<Option<f32>>,
}

/// One stored transition, borrowed: (obs, action, reward, next_obs, terminated, truncated).
pub type TransitionRef<'a> = (&'a [f32], &'a [f32], f32, &'a [f32], bool, bool);
/// One stored transition, owned.
pub type Transition = (Vec<f32>, Vec<f32>, f32, Vec<f32>, bool, bool);

pub struct ReplayBuffer {
    obs_dim: usize,
    act_dim: usize,
    capacity: usize,
    len: usize,
    pos: usize,
    obs: Vec<f32>,
    next_obs: Vec<f32>,
    actions: Vec<f32>,
    rewards: Vec<f32>,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
    modes: Vec<f32>,
}

/// The checksum a replay file written by [`ReplayBuffer::save`] ends with (its last 4 bytes).
pub fn file_checksum(path: &Path) -> Result<u32, ReplayError> {
    use std::io::{Seek, SeekFrom};
    let name = path.display().to_string();
    let read = |err| ReplayError::Read { path: name.clone(), err };
    let mut f = std::fs::File::open(path).map_err(read)?;
    f.seek(SeekFrom::End(-4)).map_err(read)?;
    let mut b = [0u8; 4];
    f.read_exact(&mut b).map_err(read)?;
    Ok(u32::from_le_bytes(b))
}

impl ReplayBuffer {
    /// Allocates the whole capacity up front (zeroed pages, so memory is committed as it fills).
    pub fn new(obs_dim: usize, act_dim: usize, capacity: usize) -> Self {
        assert!(capacity > 0 && obs_dim > 0 && act_dim > 0, "replay buffer sizes must be positive");
        Self {
            obs_dim,
            act_dim,
            capacity,
            len: 0,
            pos: 0,
            obs: vec![0.0; capacity * obs_dim],
            next_obs: vec![0.0; capacity * obs_dim],
            actions: vec![0.0; capacity * act_dim],
            rewards: vec![0.0; capacity],
            terminated: vec![false; capacity],
            truncated: vec![false; capacity],
            modes: vec![f32::NAN; capacity],
        }
    }

    pub fn len(&self) -> usize {
        self.len
    }
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
    pub fn capacity(&self) -> usize {
        self.capacity
    }
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }
    pub fn act_dim(&self) -> usize {
        self.act_dim
    }

    /// Stores one transition, overwriting the oldest once full. `next_obs` must be the true
    /// successor observation, also when the episode was truncated (not the next reset's).
    pub fn push(
        &mut self,
        obs: &[f32],
        action: &[f32],
        reward: f32,
        next_obs: &[f32],
        terminated: bool,
        truncated: bool,
    ) -> Result<(), ReplayError> {
        self.push_with_mode(obs, action, reward, next_obs, terminated, truncated, None)
    }

    /// [`Self::push`] with the mode the environment reported after the step.
    #[allow(clippy::too_many_arguments)]
    pub fn push_with_mode(
        &mut self,
        obs: &[f32],
        action: &[f32],
        reward: f32,
        next_obs: &[f32],
        terminated: bool,
        truncated: bool,
        mode: Option<f64>,
    ) -> Result<(), ReplayError> {
        if obs.len() != self.obs_dim || next_obs.len() != self.obs_dim || action.len() != self.act_dim {
            return Err(ReplayError::Shape {
                obs: obs.len(),
                act: action.len(),
                next: next_obs.len(),
                obs_dim: self.obs_dim,
                act_dim: self.act_dim,
            });
        }
        let i = self.pos;
        self.obs[i * self.obs_dim..(i + 1) * self.obs_dim].copy_from_slice(obs);
        self.next_obs[i * self.obs_dim..(i + 1) * self.obs_dim].copy_from_slice(next_obs);
        self.actions[i * self.act_dim..(i + 1) * self.act_dim].copy_from_slice(action);
        self.rewards[i] = reward;
        self.terminated[i] = terminated;
        self.truncated[i] = truncated;
        self.modes[i] = mode.map_or(f32::NAN, |m| m as f32);
        self.pos = (self.pos + 1) % self.capacity;
        self.len = (self.len + 1).min(self.capacity);
        Ok(())
    }

    /// The `k`-th stored transition, oldest first: (obs, action, reward, next_obs, terminated, truncated).
    pub fn get(&self, k: usize) -> Option<TransitionRef<'_>> {
        if k >= self.len {
            return None;
        }
        let i = (self.pos + self.capacity - self.len + k) % self.capacity;
        Some(self.row(i))
    }

    /// The mode stored with the `k`-th transition, oldest first (None where none was reported).
    pub fn mode(&self, k: usize) -> Option<f64> {
        if k >= self.len {
            return None;
        }
        let m = self.modes[(self.pos + self.capacity - self.len + k) % self.capacity];
        (!m.is_nan()).then_some(f64::from(m))
    }

    fn row(&self, i: usize) -> TransitionRef<'_> {
        (
            &self.obs[i * self.obs_dim..(i + 1) * self.obs_dim],
            &self.actions[i * self.act_dim..(i + 1) * self.act_dim],
            self.rewards[i],
            &self.next_obs[i * self.obs_dim..(i + 1) * self.obs_dim],
            self.terminated[i],
            self.truncated[i],
        )
    }

    /// Samples `batch` transitions uniformly with replacement into `out` (reusing its storage).
    pub fn sample_into(&self, batch: usize, rng: &mut Rng, out: &mut Batch) -> Result<(), ReplayError> {
        if self.len == 0 {
            return Err(ReplayError::Empty);
        }
        out.obs.clear();
        out.actions.clear();
        out.rewards.clear();
        out.next_obs.clear();
        out.terminated.clear();
        out.modes.clear();
        for _ in 0..batch {
            // Slots 0..len are exactly the filled ones (the ring only wraps once full).
            let i = rng.random_range(0..self.len);
            let (o, a, r, n, term, _) = self.row(i);
            out.obs.extend_from_slice(o);
            out.actions.extend_from_slice(a);
            out.rewards.push(r);
            out.next_obs.extend_from_slice(n);
            out.terminated.push(if term { 1.0 } else { 0.0 });
            out.modes.push(Some(self.modes[i]).filter(|m| !m.is_nan()));
        }
        Ok(())
    }

    pub fn sample(&self, batch: usize, rng: &mut Rng) -> Result<Batch, ReplayError> {
        let mut out = Batch::default();
        self.sample_into(batch, rng, &mut out)?;
        Ok(out)
    }

    /// Writes the buffer to `path` atomically (a temporary file, then a rename); returns the
    /// file's checksum (what [`file_checksum`] reads back).
    pub fn save(&self, path: &Path) -> Result<u32, ReplayError> {
        let io = |err| ReplayError::Write { path: path.display().to_string(), err };
        let mut bytes = Vec::with_capacity(64 + self.len * (2 * self.obs_dim + self.act_dim + 3) * 4);
        bytes.extend_from_slice(MAGIC);
        bytes.extend_from_slice(&VERSION.to_le_bytes());
        for v in [self.obs_dim, self.act_dim, self.capacity, self.len, self.pos] {
            bytes.extend_from_slice(&(v as u64).to_le_bytes());
        }
        for k in 0..self.len {
            let (o, a, r, n, term, trunc) = self.get(k).expect("k < len");
            let mode = self.mode(k).map_or(f32::NAN, |m| m as f32);
            for v in o.iter().chain(a).chain(std::iter::once(&r)).chain(n).chain(std::iter::once(&mode)) {
                bytes.extend_from_slice(&v.to_le_bytes());
            }
            bytes.push(u8::from(term) | (u8::from(trunc) << 1));
        }
        let crc = crc32fast::hash(&bytes);
        bytes.extend_from_slice(&crc.to_le_bytes());
        crate::logs::write_atomic(path, &bytes).map_err(io)?;
        Ok(crc)
    }

    /// Reads a buffer written by [`ReplayBuffer::save`]; a truncated or altered file is an error.
    pub fn load(path: &Path) -> Result<Self, ReplayError> {
        let name = path.display().to_string();
        let corrupt = |reason: &str| ReplayError::Corrupt { path: name.clone(), reason: reason.to_string() };
        let mut bytes = Vec::new();
        std::fs::File::open(path)
            .and_then(|mut f| f.read_to_end(&mut bytes))
            .map_err(|err| ReplayError::Read { path: name.clone(), err })?;
        if bytes.len() < 8 + 4 + 40 + 4 || &bytes[..8] != MAGIC {
            return Err(corrupt("not a sacmoe replay buffer (bad magic or too short)"));
        }
        let (body, crc) = bytes.split_at(bytes.len() - 4);
        if crc32fast::hash(body).to_le_bytes() != crc {
            return Err(corrupt("checksum mismatch: the file is truncated or corrupted"));
        }
        let version = u32::from_le_bytes(body[8..12].try_into().expect("4 bytes"));
        if !(1..=VERSION).contains(&version) {
            return Err(corrupt(&format!("format version {version}, this build reads versions 1 to {VERSION}")));
        }
        let with_modes = version >= 2;
        let u = |k: usize| u64::from_le_bytes(body[12 + 8 * k..20 + 8 * k].try_into().expect("8 bytes")) as usize;
        let (obs_dim, act_dim, capacity, len) = (u(0), u(1), u(2), u(3));
        let row = (2 * obs_dim + act_dim + 1 + usize::from(with_modes)) * 4 + 1;
        if obs_dim == 0 || act_dim == 0 || capacity == 0 || len > capacity || body.len() != 52 + len * row {
            return Err(corrupt("inconsistent header"));
        }
        let mut buf = Self::new(obs_dim, act_dim, capacity);
        let mut r = &body[52..];
        let f32s = |n: usize, r: &mut &[u8]| -> Vec<f32> {
            let mut out = vec![0.0f32; n];
            for v in out.iter_mut() {
                let mut b = [0u8; 4];
                r.read_exact(&mut b).expect("length checked above");
                *v = f32::from_le_bytes(b);
            }
            out
        };
        for _ in 0..len {
            let o = f32s(obs_dim, &mut r);
            let a = f32s(act_dim, &mut r);
            let rew = f32s(1, &mut r)[0];
            let n = f32s(obs_dim, &mut r);
            let mode = if with_modes { f32s(1, &mut r)[0] } else { f32::NAN };
            let flags = r[0];
            r = &r[1..];
            let mode = (!mode.is_nan()).then_some(f64::from(mode));
            buf.push_with_mode(&o, &a, rew, &n, flags & 1 != 0, flags & 2 != 0, mode).expect("shapes match");
        }
        // Restore the ring position so that later pushes overwrite the same slots as before.
        let pos = u(4);
        if pos >= capacity || (len < capacity && pos != len) {
            return Err(corrupt("inconsistent ring position"));
        }
        buf.rotate_to(pos);
        Ok(buf)
    }

    /// Moves the stored rows so that the next write goes to slot `pos` (rows keep their order).
    fn rotate_to(&mut self, pos: usize) {
        if pos == self.pos {
            return;
        }
        // Only reachable when full: rows are at slots 0..capacity in order from self.pos.
        let shift = (pos + self.capacity - self.pos) % self.capacity;
        self.obs.rotate_right(shift * self.obs_dim);
        self.next_obs.rotate_right(shift * self.obs_dim);
        self.actions.rotate_right(shift * self.act_dim);
        self.rewards.rotate_right(shift);
        self.terminated.rotate_right(shift);
        self.truncated.rotate_right(shift);
        self.modes.rotate_right(shift);
        self.pos = pos;
    }

    /// All stored transitions, oldest first (for tests and inspection).
    pub fn rows(&self) -> Vec<Transition> {
        (0..self.len)
            .map(|k| {
                let (o, a, r, n, t, u) = self.get(k).expect("k < len");
                (o.to_vec(), a.to_vec(), r, n.to_vec(), t, u)
            })
            .collect()
    }
}

impl std::fmt::Debug for ReplayBuffer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "ReplayBuffer(len {} of {}, obs {}, act {})", self.len, self.capacity, self.obs_dim, self.act_dim)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::seed::stream;
    use proptest::prelude::*;
    use std::collections::VecDeque;

    type Row = (Vec<f32>, Vec<f32>, f32, Vec<f32>, bool, bool);

    fn row(k: u32) -> Row {
        let f = k as f32;
        (vec![f, -f], vec![f * 0.5], f * 10.0, vec![f + 1.0, -f - 1.0], k.is_multiple_of(7), k.is_multiple_of(5))
    }

    fn push(buf: &mut ReplayBuffer, r: &Row) {
        buf.push(&r.0, &r.1, r.2, &r.3, r.4, r.5).unwrap();
    }

    proptest! {
        // The ring behaves as a bounded queue: after any number of pushes it holds the last
        // `capacity` transitions, in order, with terminated and truncated unchanged.
        #[test]
        fn ring_matches_a_bounded_queue(capacity in 1usize..20, n in 0u32..70) {
            let mut buf = ReplayBuffer::new(2, 1, capacity);
            let mut model: VecDeque<Row> = VecDeque::new();
            for k in 0..n {
                let r = row(k);
                push(&mut buf, &r);
                model.push_back(r);
                if model.len() > capacity { model.pop_front(); }
                prop_assert_eq!(buf.len(), model.len());
            }
            prop_assert_eq!(buf.rows(), model.iter().cloned().collect::<Vec<_>>());
        }

        // Every sampled transition is one of the stored ones, whole (no mixing of rows).
        #[test]
        fn samples_are_stored_rows(capacity in 1usize..20, n in 1u32..50, seed in 0u64..1000) {
            let mut buf = ReplayBuffer::new(2, 1, capacity);
            for k in 0..n { push(&mut buf, &row(k)); }
            let stored = buf.rows();
            let b = buf.sample(32, &mut stream(seed, "buffer")).unwrap();
            for j in 0..32 {
                let hit = stored.iter().any(|r| r.0 == b.obs[2*j..2*j+2] && r.1 == b.actions[j..j+1]
                    && r.2 == b.rewards[j] && r.3 == b.next_obs[2*j..2*j+2] && (r.4 as u8 as f32) == b.terminated[j]);
                prop_assert!(hit);
            }
        }

        #[test]
        fn save_load_round_trips(capacity in 1usize..12, n in 0u32..30) {
            let dir = tempfile::tempdir().unwrap();
            let path = dir.path().join("replay.bin");
            let mut buf = ReplayBuffer::new(2, 1, capacity);
            for k in 0..n { push(&mut buf, &row(k)); }
            buf.save(&path).unwrap();
            let mut back = ReplayBuffer::load(&path).unwrap();
            prop_assert_eq!(back.rows(), buf.rows());
            // Later pushes land in the same places in both.
            for k in n..n + 5 { push(&mut buf, &row(k)); push(&mut back, &row(k)); }
            prop_assert_eq!(back.rows(), buf.rows());
            prop_assert_eq!(back.pos, buf.pos);
        }
    }

    fn push_moded(buf: &mut ReplayBuffer, k: u32) {
        let r = row(k);
        let mode = (!k.is_multiple_of(3)).then_some(f64::from(k) * 0.25);
        buf.push_with_mode(&r.0, &r.1, r.2, &r.3, r.4, r.5, mode).unwrap();
    }

    fn expected_mode(k: u32) -> Option<f64> {
        (!k.is_multiple_of(3)).then_some(f64::from(k) * 0.25)
    }

    #[test]
    fn modes_follow_their_transitions_through_the_ring_files_and_samples() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("replay.bin");
        // 11 pushes into 8 slots: wrapped, so the file's rows start mid-ring.
        let mut buf = ReplayBuffer::new(2, 1, 8);
        for k in 0..11 {
            push_moded(&mut buf, k);
        }
        let first = 3;
        let modes: Vec<Option<f64>> = (0..8).map(|k| buf.mode(k)).collect();
        assert_eq!(modes, (first..11).map(expected_mode).collect::<Vec<_>>());
        buf.save(&path).unwrap();
        let mut back = ReplayBuffer::load(&path).unwrap();
        assert_eq!((0..8).map(|k| back.mode(k)).collect::<Vec<_>>(), modes);
        push_moded(&mut back, 11);
        assert_eq!(back.mode(7), expected_mode(11));
        // A sampled row's mode is its own row's (obs[0] is the row's k).
        let b = back.sample(64, &mut stream(1, "buffer")).unwrap();
        for j in 0..64 {
            let k = b.obs[2 * j] as u32;
            assert_eq!(b.modes[j].map(f64::from), expected_mode(k), "row {k}");
        }
    }

    #[test]
    fn version_1_files_are_read_without_modes() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("replay.bin");
        let mut buf = ReplayBuffer::new(2, 1, 8);
        for k in 0..5 {
            push(&mut buf, &row(k));
        }
        // A version 1 file, as earlier builds wrote it: no mode column.
        let mut bytes = MAGIC.to_vec();
        bytes.extend_from_slice(&1u32.to_le_bytes());
        for v in [2u64, 1, 8, 5, 5] {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
        for (o, a, r, n, t, u) in buf.rows() {
            for v in o.iter().chain(&a).chain(std::iter::once(&r)).chain(&n) {
                bytes.extend_from_slice(&v.to_le_bytes());
            }
            bytes.push(u8::from(t) | (u8::from(u) << 1));
        }
        let crc = crc32fast::hash(&bytes);
        bytes.extend_from_slice(&crc.to_le_bytes());
        std::fs::write(&path, &bytes).unwrap();
        let back = ReplayBuffer::load(&path).unwrap();
        assert_eq!(back.rows(), buf.rows());
        assert!((0..5).all(|k| back.mode(k).is_none()));
        // Version 3 is refused by name.
        bytes[8..12].copy_from_slice(&3u32.to_le_bytes());
        let n = bytes.len() - 4;
        let crc = crc32fast::hash(&bytes[..n]);
        bytes[n..].copy_from_slice(&crc.to_le_bytes());
        std::fs::write(&path, &bytes).unwrap();
        let err = ReplayBuffer::load(&path).unwrap_err().to_string();
        assert!(err.contains("format version 3"), "{err}");
    }

    #[test]
    fn sampling_is_seeded() {
        let mut buf = ReplayBuffer::new(2, 1, 100);
        for k in 0..100 {
            push(&mut buf, &row(k));
        }
        let a = buf.sample(64, &mut stream(3, "buffer")).unwrap();
        let b = buf.sample(64, &mut stream(3, "buffer")).unwrap();
        let c = buf.sample(64, &mut stream(4, "buffer")).unwrap();
        assert_eq!(a, b);
        assert_ne!(a, c);
    }

    #[test]
    fn terminated_and_truncated_are_kept_apart() {
        let mut buf = ReplayBuffer::new(1, 1, 4);
        buf.push(&[0.0], &[0.0], 1.0, &[9.0], false, true).unwrap(); // time limit: bootstrap
        buf.push(&[1.0], &[0.0], 1.0, &[8.0], true, false).unwrap(); // terminal: no bootstrap
        assert_eq!(buf.get(0).unwrap().3, &[9.0], "true final observation kept on truncation");
        assert!(!buf.get(0).unwrap().4 && buf.get(0).unwrap().5);
        let b = buf.sample(200, &mut stream(0, "buffer")).unwrap();
        for j in 0..200 {
            // Truncated rows (obs 0) have mask 0, terminated rows (obs 1) mask 1.
            assert_eq!(b.terminated[j], b.obs[j]);
        }
    }

    #[test]
    fn truncated_or_garbage_files_are_errors() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("replay.bin");
        let mut buf = ReplayBuffer::new(2, 1, 8);
        for k in 0..5 {
            push(&mut buf, &row(k));
        }
        buf.save(&path).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        std::fs::write(&path, &bytes[..bytes.len() - 9]).unwrap();
        let err = ReplayBuffer::load(&path).unwrap_err().to_string();
        assert!(err.contains("truncated or corrupted"), "{err}");
        std::fs::write(&path, b"hello world, not a buffer at all, but long enough to pass the size check").unwrap();
        let err = ReplayBuffer::load(&path).unwrap_err().to_string();
        assert!(err.contains("not a sacmoe replay buffer"), "{err}");
        assert!(buf.push(&[0.0], &[0.0], 0.0, &[0.0, 0.0], false, false).is_err());
    }
}
