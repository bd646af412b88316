//! `sacmoe_agents._agents`: sacmoe's trainer for any Gymnasium environment, behind the Python
//! classes `sacmoe.SAC` and `sacmoe.SACMoE` (`python/sacmoe/agents.py`, which turns
//! stable-baselines3's arguments into a sacmoe config and calls this).
//!
//! - `Model(config_toml, sets, obs_low, obs_high, act_low, act_high, seed, device, threads,
//!   gymnasium)`: an agent of that config, as its seed initialises it, and an empty run folder
//!   (a temporary one) that its trainings write.
//! - `learn(env, steps, on_step, progress_bar, verbose, log_interval)`: trains `steps` more
//!   environment steps with the same loop as `sacmoe train` (`sacmoe_agent::train`), the
//!   environment being the Python object (`reset` / `step` are the only Python calls). The
//!   first call starts the run; later ones resume it from its checkpoint. `on_step(step,
//!   episodes, live)` runs after every step with `live`, the running model lent for that call:
//!   its `predict`, `save` (a checkpoint at that step, then the copy) and `actor_state` are
//!   what stable-baselines3's callbacks (EvalCallback, CheckpointCallback) call mid-training.
//! - `predict(obs[n, obs_dim], deterministic)`, in the action space's units.
//! - `save(folder)` copies the run folder (a folder `sacmoe eval`, `analyze`, `plot` and
//!   `train --resume` read); `Model.load(folder, device, threads)` copies it back.
//!
//! An exception raised by the environment or the callback stops the training and is raised
//! again, unchanged, once the run folder is consistent; a Ctrl-C between steps stops it at the
//! step (checkpointed) and raises KeyboardInterrupt.

use std::cell::{Cell, RefCell};
use std::path::{Path, PathBuf};
use std::ptr::NonNull;
use std::sync::{Arc, Mutex};

use numpy::{PyArray1, PyArray2, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{IntoPyDict, PyDict};

use sacmoe_agent::checkpoint::Checkpoint;
use sacmoe_agent::error::TrainError;
use sacmoe_agent::run_folder::{self, CHECKPOINT_FILE};
use sacmoe_agent::train::{self, Hooks, Progress, RunOptions};
use sacmoe_agent::Sac;
use sacmoe_core::config::RawConfig;
use sacmoe_core::seed::{stream, Rng};
use sacmoe_core::{BoxSpace, Env, EnvError, Info, ResetOptions, Step, Transition, VecEnv, VecStep};

/// Two float32 arrays (the actor's mean and log_std).
type ArrayPair<'py> = (Bound<'py, PyArray2<f32>>, Bound<'py, PyArray2<f32>>);

fn value_error(e: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(e.to_string())
}

/// Where a Python exception raised inside a training waits until the training has stopped.
type Slot = Arc<Mutex<Option<PyErr>>>;

fn keep(slot: &Slot, e: PyErr) {
    if let Ok(mut s) = slot.lock() {
        s.get_or_insert(e);
    }
}

/// Keeps the exception for `learn` to raise; the trainer sees its text.
fn keep_env_error(slot: &Slot, e: PyErr) -> EnvError {
    let text = e.to_string();
    keep(slot, e);
    EnvError::External(text)
}

/// `obs` (any array-like) as flat float32 values, `n` of them; otherwise the error `mismatch`
/// makes from the count found (`None`: `obs` is not an array of numbers at all, with numpy's
/// reason).
fn flat_f32(
    obs: &Bound<'_, PyAny>,
    n: usize,
    mismatch: impl FnOnce(Option<usize>) -> String,
) -> PyResult<Result<Vec<f32>, EnvError>> {
    let np = obs.py().import("numpy")?;
    let flat = match np.call_method1("ascontiguousarray", (obs, "float32")) {
        Ok(a) => a.call_method1("reshape", (-1,))?,
        Err(e) => return Ok(Err(EnvError::External(format!("{} ({e})", mismatch(None))))),
    };
    let flat: PyReadonlyArray1<'_, f32> = flat.extract()?;
    let v = flat.as_slice()?;
    Ok(if v.len() == n { Ok(v.to_vec()) } else { Err(EnvError::External(mismatch(Some(v.len())))) })
}

/// `what has N values` for a count found, `what is not an array of numbers` for none.
fn values(got: Option<usize>) -> String {
    got.map_or_else(|| "is not an array of numbers".into(), |g| format!("has {g} values"))
}

/// `x` (any array-like) as a list of `T` through numpy's `dtype`.
fn list_of<'py, T>(x: &Bound<'py, PyAny>, dtype: &str) -> PyResult<Vec<T>>
where
    for<'a> Vec<T>: FromPyObject<'a, 'py, Error = PyErr>,
{
    x.py().import("numpy")?.call_method1("asarray", (x, dtype))?.call_method0("tolist")?.extract()
}

/// A Gymnasium environment (any Python object with `reset` and `step`) as a sacmoe [`Env`].
/// Observations are flattened to float32; actions go in as float32 arrays of the action
/// space's shape. The state round-trips (exact resume) when the unwrapped environment has
/// `sacmoe_save_state` / `sacmoe_load_state`, as sacmoe's own do.
struct PyEnv {
    env: Py<PyAny>,
    obs: BoxSpace,
    act: BoxSpace,
    slot: Slot,
}

impl PyEnv {
    fn fail(&self, e: PyErr) -> EnvError {
        keep_env_error(&self.slot, e)
    }

    fn observation(&self, obs: &Bound<'_, PyAny>, call: &str) -> PyResult<Result<Vec<f32>, EnvError>> {
        let d = self.obs.dim();
        flat_f32(obs, d, |got| format!("env.{call}()'s observation {}; the observation space has {d}", values(got)))
    }
}

impl Env for PyEnv {
    fn observation_space(&self) -> &BoxSpace {
        &self.obs
    }

    fn action_space(&self) -> &BoxSpace {
        &self.act
    }

    fn reward_terms(&self) -> &[&'static str] {
        &[]
    }

    fn reset(&mut self, seed: Option<u64>, options: &ResetOptions) -> Result<(Vec<f32>, Info), EnvError> {
        Python::attach(|py| {
            let run = || -> PyResult<Result<Vec<f32>, EnvError>> {
                let kwargs = PyDict::new(py);
                kwargs.set_item("seed", seed)?;
                if let Some(c) = &options.context {
                    let o = PyDict::new(py);
                    o.set_item("context", c.id)?;
                    kwargs.set_item("options", o)?;
                }
                let out = self.env.bind(py).call_method("reset", (), Some(&kwargs))?;
                let obs = out.get_item(0)?;
                self.observation(&obs, "reset")
            };
            match run() {
                Ok(r) => r.map(|obs| (obs, Info::default())),
                Err(e) => Err(self.fail(e)),
            }
        })
    }

    fn step(&mut self, action: &[f32]) -> Result<Step, EnvError> {
        Python::attach(|py| {
            let run = || -> PyResult<Result<Step, EnvError>> {
                let out = self.env.bind(py).call_method1("step", (PyArray1::from_slice(py, action),))?;
                let obs = match self.observation(&out.get_item(0)?, "step")? {
                    Ok(obs) => obs,
                    Err(e) => return Ok(Err(e)),
                };
                let reward: f64 = out.get_item(1)?.extract()?;
                let terminated = out.get_item(2)?.is_truthy()?;
                let truncated = out.get_item(3)?.is_truthy()?;
                Ok(Ok(Step { obs, reward, terminated, truncated, info: Info::default() }))
            };
            match run() {
                Ok(r) => r,
                Err(e) => Err(self.fail(e)),
            }
        })
    }

    /// The environment's `sacmoe_save_state()` text, kept as it is (a JSON number of Python's
    /// could be wider than a float: its bit generator's 128-bit state).
    fn save_state(&self) -> serde_json::Value {
        Python::attach(|py| {
            let u = self.env.bind(py).getattr("unwrapped").ok()?;
            if !u.hasattr("sacmoe_save_state").unwrap_or(false) {
                return None;
            }
            u.call_method0("sacmoe_save_state").ok()?.extract::<String>().ok()
        })
        .map_or(serde_json::Value::Null, |text| serde_json::json!({ "python": text }))
    }

    fn load_state(&mut self, state: &serde_json::Value) -> Result<(), EnvError> {
        let Some(text) = state.get("python").and_then(serde_json::Value::as_str) else {
            return Err(EnvError::NoState);
        };
        Python::attach(|py| {
            let run = || -> PyResult<()> {
                let env = self.env.bind(py);
                // A reset first, so that Gymnasium's wrappers (order enforcing) let it step.
                env.call_method("reset", (), Some(&[("seed", 0)].into_py_dict(py)?))?;
                env.getattr("unwrapped")?.call_method1("sacmoe_load_state", (text,))?;
                Ok(())
            };
            run().map_err(|e| self.fail(e))
        })
    }
}

/// How a Python vector environment starts a sub-environment's next episode.
#[derive(Clone, Copy, PartialEq)]
enum VecKind {
    /// Gymnasium's next-step autoreset: the step after an episode's end only resets.
    GymNextStep,
    /// Gymnasium's same-step autoreset: the last observation in `infos["final_obs"]`.
    GymSameStep,
    /// stable-baselines3's `VecEnv`: same-step, the last observation in each info's
    /// `terminal_observation`, a time limit's end marked `TimeLimit.truncated`.
    Sb3,
}

/// A Python vector environment (Gymnasium's `VectorEnv`, sacmoe's `make_vec`, SB3's `VecEnv`)
/// as a sacmoe [`VecEnv`].
struct PyVecEnv {
    env: Py<PyAny>,
    n: usize,
    obs: BoxSpace,
    act: BoxSpace,
    kind: VecKind,
    slot: Slot,
    /// Next-step autoreset: sub-environments whose next step only resets them.
    resetting: Vec<bool>,
}

impl PyVecEnv {
    fn rows(&self, obs: &Bound<'_, PyAny>, what: &str) -> PyResult<Result<Vec<Vec<f32>>, EnvError>> {
        let (d, n) = (self.obs.dim(), self.n);
        let flat = flat_f32(obs, n * d, |got| {
            format!("the vector environment's {what} {}; {n} sub-environments of {d} were expected", values(got))
        })?;
        Ok(flat.map(|v| v.chunks(d).map(<[f32]>::to_vec).collect()))
    }

    fn one(&self, obs: &Bound<'_, PyAny>, what: &str) -> PyResult<Result<Vec<f32>, EnvError>> {
        let d = self.obs.dim();
        flat_f32(obs, d, |got| format!("{what} {}; the observation space has {d}", values(got)))
    }

    fn step_py(&mut self, py: Python<'_>, actions: &[Vec<f32>]) -> PyResult<Result<Vec<VecStep>, EnvError>> {
        let flat: Vec<f32> = actions.iter().flatten().copied().collect();
        let a = PyArray1::from_vec(py, flat).reshape([self.n, self.act.dim()])?;
        let out = self.env.bind(py).call_method1("step", (a,))?;
        let obs = match self.rows(&out.get_item(0)?, "observation")? {
            Ok(o) => o,
            Err(e) => return Ok(Err(e)),
        };
        let rewards: Vec<f64> = list_of(&out.get_item(1)?, "float64")?;
        let flags = |x: Bound<'_, PyAny>| -> PyResult<Vec<bool>> { list_of(&x, "bool") };
        let mut steps = Vec::with_capacity(self.n);
        match self.kind {
            VecKind::GymNextStep | VecKind::GymSameStep => {
                let (term, trunc) = (flags(out.get_item(2)?)?, flags(out.get_item(3)?)?);
                let infos = out.get_item(4)?;
                for (i, next_obs) in obs.into_iter().enumerate() {
                    let done = term[i] || trunc[i];
                    let transition = match self.kind {
                        VecKind::GymNextStep if self.resetting[i] => None,
                        VecKind::GymSameStep if done => {
                            let last = infos.get_item("final_obs")?.get_item(i)?;
                            let obs = match self.one(&last, "infos[\"final_obs\"]")? {
                                Ok(o) => o,
                                Err(e) => return Ok(Err(e)),
                            };
                            Some(Transition { obs, reward: rewards[i], terminated: term[i], truncated: trunc[i] })
                        }
                        _ => Some(Transition {
                            obs: next_obs.clone(),
                            reward: rewards[i],
                            terminated: term[i],
                            truncated: trunc[i],
                        }),
                    };
                    if self.kind == VecKind::GymNextStep {
                        self.resetting[i] = transition.is_some() && done;
                    }
                    steps.push(VecStep { transition, next_obs });
                }
            }
            VecKind::Sb3 => {
                let dones = flags(out.get_item(2)?)?;
                let infos = out.get_item(3)?;
                for (i, next_obs) in obs.into_iter().enumerate() {
                    let info = infos.get_item(i)?;
                    let truncated =
                        dones[i] && info.call_method1("get", ("TimeLimit.truncated", false))?.is_truthy()?;
                    let successor = if dones[i] {
                        match self.one(&info.get_item("terminal_observation")?, "infos[i][\"terminal_observation\"]")? {
                            Ok(o) => o,
                            Err(e) => return Ok(Err(e)),
                        }
                    } else {
                        next_obs.clone()
                    };
                    let transition = Transition {
                        obs: successor,
                        reward: rewards[i],
                        terminated: dones[i] && !truncated,
                        truncated,
                    };
                    steps.push(VecStep { transition: Some(transition), next_obs });
                }
            }
        }
        Ok(Ok(steps))
    }
}

impl VecEnv for PyVecEnv {
    fn num_envs(&self) -> usize {
        self.n
    }

    fn observation_space(&self) -> &BoxSpace {
        &self.obs
    }

    fn action_space(&self) -> &BoxSpace {
        &self.act
    }

    fn reset(&mut self, seed: u64) -> Result<Vec<Vec<f32>>, EnvError> {
        self.resetting = vec![false; self.n];
        Python::attach(|py| {
            let run = || -> PyResult<Result<Vec<Vec<f32>>, EnvError>> {
                let env = self.env.bind(py);
                let obs = if self.kind == VecKind::Sb3 {
                    env.call_method1("seed", (seed,))?;
                    env.call_method0("reset")?
                } else {
                    env.call_method("reset", (), Some(&[("seed", seed)].into_py_dict(py)?))?.get_item(0)?
                };
                self.rows(&obs, "first observation")
            };
            run().unwrap_or_else(|e| Err(keep_env_error(&self.slot, e)))
        })
    }

    fn step(&mut self, actions: &[Vec<f32>]) -> Result<Vec<VecStep>, EnvError> {
        Python::attach(|py| match self.step_py(py, actions) {
            Ok(r) => r,
            Err(e) => Err(keep_env_error(&self.slot, e)),
        })
    }

    fn resets_next(&self, i: usize) -> bool {
        self.resetting.get(i).copied().unwrap_or(false)
    }
}

/// A run's agent from its checkpoint `ckpt` (read from `path`), for observations and actions
/// of `dims`, the step count it was saved at and the run's seed.
fn agent_at(
    ckpt: &Checkpoint,
    path: &Path,
    dims: (usize, usize),
    device: tch::Device,
) -> Result<(Sac, usize, u64), TrainError> {
    let cfg = RawConfig::from_toml(&ckpt.header.config, &path.display().to_string())?.validate()?;
    let (_, sac, seed) = run_folder::agent_of(ckpt, path, cfg, dims, device)?;
    let steps = ckpt.header.trainer.get("steps").and_then(serde_json::Value::as_u64).unwrap_or(0) as usize;
    Ok((sac, steps, seed))
}

/// Copies the files of run folder `from` into `to` (created), each written whole before it
/// replaces the old one; replay files of `to` that `from` does not have are removed.
fn copy_run(from: &Path, to: &Path) -> std::io::Result<()> {
    std::fs::create_dir_all(to)?;
    let mut names = Vec::new();
    for entry in std::fs::read_dir(from)? {
        let entry = entry?;
        let name = entry.file_name();
        if name == ".sacmoe.lock" || !entry.file_type()?.is_file() {
            continue;
        }
        let tmp = to.join(format!(".{}.tmp", name.to_string_lossy()));
        std::fs::copy(entry.path(), &tmp)?;
        std::fs::rename(&tmp, to.join(&name))?;
        names.push(name);
    }
    for entry in std::fs::read_dir(to)? {
        let entry = entry?;
        let name = entry.file_name();
        let stale = name.to_string_lossy().starts_with("replay-") && !names.contains(&name);
        if stale {
            std::fs::remove_file(entry.path())?;
        }
    }
    Ok(())
}

/// The message of a training error, for Python.
fn train_error(e: TrainError) -> PyErr {
    match e {
        TrainError::Config(_) | TrainError::Memory(_) | TrainError::Device(_) => value_error(e),
        _ => PyRuntimeError::new_err(e.to_string()),
    }
}

#[pyclass(module = "sacmoe_agents._agents", unsendable)]
struct Model {
    raw: RawConfig,
    /// Holds the run folder (`run/` in it) while the model lives.
    work: tempfile::TempDir,
    seed: u64,
    device: tch::Device,
    threads: usize,
    obs: BoxSpace,
    act: BoxSpace,
    /// What `meta.json` records of the Python environment (its id, the spaces, its contexts).
    gymnasium: serde_json::Value,
    /// The environment's own contexts `0..n` the curriculum picks among, if any.
    contexts: Option<usize>,
    sac: Sac,
    steps: usize,
    predict_rng: Rng,
}

fn work_dir() -> PyResult<tempfile::TempDir> {
    tempfile::Builder::new()
        .prefix("sacmoe-model-")
        .tempdir()
        .map_err(|e| PyRuntimeError::new_err(format!("cannot create the model's run folder: {e}")))
}

impl Model {
    fn run_dir(&self) -> PathBuf {
        self.work.path().join("run")
    }
}

/// Adds the Python environment's record to the meta.json of run folder `run`.
fn record_gymnasium(run: &Path, record: &serde_json::Value) -> PyResult<()> {
    let path = run.join("meta.json");
    let text =
        std::fs::read_to_string(&path).map_err(|e| PyRuntimeError::new_err(format!("{}: {e}", path.display())))?;
    let mut meta: serde_json::Value = serde_json::from_str(&text).map_err(value_error)?;
    meta["gymnasium"] = record.clone();
    let text = serde_json::to_string_pretty(&meta).map_err(value_error)?;
    sacmoe_core::logs::write_atomic(&path, text.as_bytes())
        .map_err(|e| PyRuntimeError::new_err(format!("{}: {e}", path.display())))
}

/// Copies run folder `run` to `folder` (created; an existing run folder there is replaced).
fn save_run(run: &Path, folder: &Path) -> PyResult<()> {
    if !run_folder::has_checkpoint(run) {
        return Err(value_error("nothing to save yet: call learn() first (a saved model is a trained run folder)"));
    }
    if folder.is_file() {
        return Err(value_error(format!("{} is a file; save() writes a run folder: give a folder", folder.display())));
    }
    let occupied = folder.read_dir().map(|mut d| d.next().is_some()).unwrap_or(false);
    if occupied && !run_folder::has_checkpoint(folder) {
        return Err(value_error(format!(
            "{} holds files that are not a sacmoe run folder; save into a new or empty folder",
            folder.display()
        )));
    }
    copy_run(run, folder).map_err(|e| PyRuntimeError::new_err(format!("saving to {}: {e}", folder.display())))
}

/// Actions of `sac` for observations `obs` `[n, obs_dim]`, in the action space `act`'s units:
/// the policy's mean through tanh when `deterministic`, else a sample drawn from `rng`.
fn predict_rows<'py>(
    py: Python<'py>,
    sac: &Sac,
    obs_dim: usize,
    act: &BoxSpace,
    obs: PyReadonlyArray2<'py, f32>,
    deterministic: bool,
    rng: &mut Rng,
) -> PyResult<Bound<'py, PyArray2<f32>>> {
    let shape = obs.shape();
    if shape[1] != obs_dim {
        return Err(value_error(format!(
            "observations of {} values; the model's observation space has {obs_dim}",
            shape[1]
        )));
    }
    let flat = obs.as_slice().map_err(value_error)?;
    let mut rows = Vec::with_capacity(shape[0] * act.dim());
    for o in flat.chunks(obs_dim) {
        let a = if deterministic { sac.act(o, None) } else { sac.act(o, Some(rng)) };
        rows.extend(act.unscale(&a));
    }
    PyArray1::from_vec(py, rows).reshape([shape[0], act.dim()])
}

/// An action box's `(low, high)`.
fn bounds(act: &BoxSpace) -> (Vec<f32>, Vec<f32>) {
    (act.low().to_vec(), act.high().to_vec())
}

/// `sac`'s actor parameters, `(name, float32 array of its shape)` in the store's order.
fn actor_state<'py>(py: Python<'py>, sac: &Sac) -> PyResult<Vec<(String, Bound<'py, numpy::PyArrayDyn<f32>>)>> {
    let store = sac.actor.params();
    store
        .names()
        .iter()
        .zip(store.params())
        .map(|(name, t)| {
            let shape: Vec<usize> = t.size().iter().map(|&d| d as usize).collect();
            let values = sacmoe_agent::params::tensor_to_vec(t);
            Ok((name.clone(), PyArray1::from_vec(py, values).reshape(shape)?))
        })
        .collect()
}

/// The running training, lent to the Python callback for the length of one call
/// ([`train::Live`]): what stable-baselines3's callbacks ask of the model in the middle of
/// `learn` (EvalCallback's `predict`, CheckpointCallback's `save`).
#[pyclass(module = "sacmoe_agents._agents", unsendable)]
struct Live {
    /// The trainer while a callback runs (set by [`lend`], cleared when the lending ends).
    trainer: Cell<Option<NonNull<dyn train::Live + 'static>>>,
    /// A method is using `trainer` (no second reference is made from it meanwhile).
    busy: Cell<bool>,
    predict_rng: RefCell<Rng>,
    obs_dim: usize,
    act: BoxSpace,
    run: PathBuf,
    gymnasium: serde_json::Value,
    /// The run's config as JSON (`Model.config_json`'s).
    config: String,
}

/// Clears the lent trainer when dropped: the borrow it came from ends right after.
struct Lending<'a>(&'a Live);

impl Drop for Lending<'_> {
    fn drop(&mut self) {
        self.0.trainer.set(None);
    }
}

/// Lends `trainer` to `live` until the returned guard drops.
fn lend<'a>(live: &'a Live, trainer: &mut dyn train::Live) -> Lending<'a> {
    let ptr: NonNull<dyn train::Live + '_> = NonNull::from(trainer);
    // SAFETY: only the lifetime is erased. The guard clears the pointer before the borrow of
    // `trainer` ends (the caller drops it inside the hook that holds that borrow), and
    // `Live::with` never uses a cleared one.
    let ptr: NonNull<dyn train::Live + 'static> = unsafe { std::mem::transmute(ptr) };
    live.trainer.set(Some(ptr));
    Lending(live)
}

impl Live {
    fn with<R>(&self, what: &str, f: impl FnOnce(&mut dyn train::Live) -> PyResult<R>) -> PyResult<R> {
        let Some(mut ptr) = self.trainer.get() else {
            return Err(PyRuntimeError::new_err(format!(
                "model.{what}() during learn() works from a callback's on_step (the trainer is lent to it for \
                 that call); call it there, or after learn returns"
            )));
        };
        if self.busy.replace(true) {
            return Err(PyRuntimeError::new_err(format!(
                "model.{what}() from inside another call on the running model (an environment's state saved \
                 by save()): not supported"
            )));
        }
        // Cleared however `f` ends (a panic included).
        let _busy = Busy(&self.busy);
        // SAFETY: set by `lend` for the hook's call that is running now, whose `&mut dyn Live`
        // is not used while the callback runs; `busy` makes this the only reference from it.
        f(unsafe { ptr.as_mut() })
    }
}

/// Clears [`Live::busy`] when dropped.
struct Busy<'a>(&'a Cell<bool>);

impl Drop for Busy<'_> {
    fn drop(&mut self) {
        self.0.set(false);
    }
}

#[pymethods]
impl Live {
    fn predict<'py>(
        &self,
        py: Python<'py>,
        obs: PyReadonlyArray2<'py, f32>,
        deterministic: bool,
    ) -> PyResult<Bound<'py, PyArray2<f32>>> {
        self.with("predict", |t| {
            predict_rows(py, t.agent(), self.obs_dim, &self.act, obs, deterministic, &mut self.predict_rng.borrow_mut())
        })
    }

    /// Writes the run folder's checkpoint at this step (the training goes on unchanged) and
    /// copies the folder to `folder`, as `Model.save` does after learn.
    fn save(&self, folder: PathBuf) -> PyResult<()> {
        self.with("save", |t| {
            t.checkpoint().map_err(train_error)?;
            record_gymnasium(&self.run, &self.gymnasium)?;
            save_run(&self.run, &folder)
        })
    }

    fn actor_state<'py>(&self, py: Python<'py>) -> PyResult<Vec<(String, Bound<'py, numpy::PyArrayDyn<f32>>)>> {
        self.with("policy_torch", |t| actor_state(py, t.agent()))
    }

    /// As `Model.config_json` (what `policy_torch()` builds the network from).
    #[getter]
    fn config_json(&self) -> &str {
        &self.config
    }

    /// As `Model.action_bounds`.
    #[getter]
    fn action_bounds(&self) -> (Vec<f32>, Vec<f32>) {
        bounds(&self.act)
    }
}

/// The record of the spaces in meta.json.
fn spaces_record(id: Option<String>, obs: &BoxSpace, act: &BoxSpace, contexts: Option<usize>) -> serde_json::Value {
    // JSON has no infinity: unbounded observation bounds are written as null.
    let finite = |v: &[f32]| -> Vec<Option<f32>> { v.iter().map(|x| x.is_finite().then_some(*x)).collect() };
    serde_json::json!({
        "id": id,
        "observation_low": finite(obs.low()),
        "observation_high": finite(obs.high()),
        "action_low": act.low(),
        "action_high": act.high(),
        "contexts": contexts,
    })
}

fn space_from_record(v: &serde_json::Value, low: &str, high: &str, inf: f32) -> Option<BoxSpace> {
    let read = |key: &str, default: f32| -> Option<Vec<f32>> {
        v.get(key)?.as_array()?.iter().map(|x| Some(x.as_f64().map_or(default, |x| x as f32))).collect()
    };
    BoxSpace::new(read(low, -inf)?, read(high, inf)?).ok()
}

#[pymethods]
impl Model {
    #[new]
    #[pyo3(signature = (config_toml, sets, obs_low, obs_high, act_low, act_high, seed, device, threads, gymnasium_id=None, contexts=None))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        config_toml: Option<&str>,
        sets: Vec<String>,
        obs_low: Vec<f32>,
        obs_high: Vec<f32>,
        act_low: Vec<f32>,
        act_high: Vec<f32>,
        seed: u64,
        device: &str,
        threads: usize,
        gymnasium_id: Option<String>,
        contexts: Option<usize>,
    ) -> PyResult<Self> {
        let base = match config_toml {
            Some(text) => RawConfig::from_toml(text, "the environment's sacmoe config").map_err(value_error)?,
            None => RawConfig::default(),
        };
        let cfg = base.with_overrides(&sets).map_err(value_error)?.validate().map_err(value_error)?;
        let obs = BoxSpace::new(obs_low, obs_high).map_err(|e| value_error(format!("observation space: {e}")))?;
        let act = BoxSpace::new(act_low, act_high).map_err(|e| value_error(format!("action space: {e}")))?;
        if !act.is_bounded() {
            return Err(value_error("the action space must be bounded (SAC squashes its actions into it)"));
        }
        let device = sacmoe_agent::device::parse_device(device).map_err(value_error)?;
        sacmoe_agent::device::set_threads(threads);
        tch::manual_seed(seed as i64);
        let sac = run_folder::initial_agent(&cfg, seed, (obs.dim(), act.dim()), device);
        let gymnasium = spaces_record(gymnasium_id, &obs, &act, contexts);
        Ok(Self {
            contexts,
            raw: cfg.raw,
            work: work_dir()?,
            seed,
            device,
            threads,
            obs,
            act,
            gymnasium,
            sac,
            steps: 0,
            predict_rng: stream(seed, "predict"),
        })
    }

    /// Trains `steps` more environment steps on `env`; returns the step count reached.
    /// `on_step(step, episodes, live)` runs after every step (False stops the training there);
    /// `live` ([`Live`]) is the running model, for that call.
    /// `env_kind`: `env` (one Gymnasium environment), `next_step` / `same_step` (a Gymnasium
    /// vector environment of `num_envs`, by its autoreset mode) or `sb3` (SB3's VecEnv).
    #[pyo3(signature = (env, steps, on_step=None, progress_bar=false, verbose=0, log_interval=4, env_kind="env", num_envs=1))]
    #[allow(clippy::too_many_arguments)]
    fn learn(
        &mut self,
        py: Python<'_>,
        env: Py<PyAny>,
        steps: usize,
        on_step: Option<Py<PyAny>>,
        progress_bar: bool,
        verbose: u8,
        log_interval: usize,
        env_kind: &str,
        num_envs: usize,
    ) -> PyResult<usize> {
        let vec_kind = match env_kind {
            "env" => None,
            "next_step" => Some(VecKind::GymNextStep),
            "same_step" => Some(VecKind::GymSameStep),
            "sb3" => Some(VecKind::Sb3),
            other => return Err(value_error(format!("env_kind {other:?}: env, next_step, same_step or sb3"))),
        };
        if vec_kind.is_some() && num_envs == 0 {
            return Err(value_error("a vector environment of 0 sub-environments"));
        }
        let total = self.steps + steps;
        let out = self.run_dir();
        let opts = RunOptions {
            out: out.clone(),
            seed: self.seed,
            device: self.device,
            threads: self.threads,
            command_line: format!("python: learn({steps}) from step {}", self.steps),
        };
        let slot: Slot = Arc::default();
        let (obs, act, contexts) = (self.obs.clone(), self.act.clone(), self.contexts);
        let bar = progress_bar.then(|| {
            let bar = indicatif::ProgressBar::new(steps as u64);
            bar.set_style(
                indicatif::ProgressStyle::with_template(
                    "{bar:40} {pos}/{len} steps [{elapsed} < {eta}, {per_sec}] {msg}",
                )
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
            );
            bar
        });
        let start = self.steps;
        let live = Py::new(
            py,
            Live {
                trainer: Cell::new(None),
                busy: Cell::new(false),
                predict_rng: RefCell::new(self.predict_rng.clone()),
                obs_dim: self.obs.dim(),
                act: self.act.clone(),
                run: out.clone(),
                gymnasium: self.gymnasium.clone(),
                config: self.config_json()?,
            },
        )?;
        let first = !run_folder::has_checkpoint(&out);
        let cfg = if first {
            // A first training, or one that failed before its first checkpoint: from step 0.
            if out.exists() {
                std::fs::remove_dir_all(&out)
                    .map_err(|e| PyRuntimeError::new_err(format!("{}: {e}", out.display())))?;
            }
            let mut raw = self.raw.clone();
            raw.train.steps = total;
            Some(raw.validate().map_err(value_error)?)
        } else {
            None
        };
        // The updates run without the GIL: with torch imported, libtorch's autograd engine is
        // torch's Python one, which refuses to run while the GIL is held. Each environment
        // call and the callback take it back.
        let result = py.detach(|| {
            let mut make = || -> Result<Box<dyn Env>, TrainError> {
                let env = Python::attach(|py| env.clone_ref(py));
                let env = PyEnv { env, obs: obs.clone(), act: act.clone(), slot: slot.clone() };
                Ok(sacmoe_core::wrappers::standard(env, None))
            };
            let mut make_vec = || -> Result<Box<dyn VecEnv>, TrainError> {
                let env = Python::attach(|py| env.clone_ref(py));
                Ok(Box::new(PyVecEnv {
                    env,
                    n: num_envs,
                    obs: obs.clone(),
                    act: act.clone(),
                    kind: vec_kind.unwrap_or(VecKind::Sb3),
                    slot: slot.clone(),
                    resetting: Vec::new(),
                }))
            };
            let mut last_logged = usize::MAX;
            let t0 = std::time::Instant::now();
            let mut hook = |p: &Progress, trainer: &mut dyn train::Live| -> bool {
                if let Some(bar) = &bar {
                    bar.set_position((p.step - start) as u64);
                    if let (Some(r), true) = (p.recent_return, p.step.is_multiple_of(100)) {
                        bar.set_message(format!("ep_rew_mean {r:.1}"));
                    }
                }
                let log = verbose > 0 && log_interval > 0 && p.episodes > 0;
                if log && p.episodes.is_multiple_of(log_interval) && p.episodes != last_logged {
                    last_logged = p.episodes;
                    let fps = (p.step - start) as f64 / t0.elapsed().as_secs_f64().max(1e-9);
                    let r = p.recent_return.map_or("-".into(), |r| format!("{r:.2}"));
                    println!("steps {:>8} | episodes {:>6} | ep_rew_mean {r:>10} | fps {fps:>6.0}", p.step, p.episodes);
                }
                let checked = Python::attach(|py| {
                    py.check_signals()?;
                    let Some(f) = &on_step else { return Ok(true) };
                    let live = live.bind(py);
                    let lent = live.borrow();
                    let _lending = lend(&lent, trainer);
                    f.bind(py).call1((p.step, p.episodes, live))?.is_truthy()
                });
                checked.unwrap_or_else(|e| {
                    keep(&slot, e);
                    false
                })
            };
            let hooks = if vec_kind.is_some() {
                Hooks { make_vec_env: Some(&mut make_vec), on_step: Some(&mut hook), contexts, ..Hooks::default() }
            } else {
                Hooks { make_env: Some(&mut make), on_step: Some(&mut hook), contexts, ..Hooks::default() }
            };
            match cfg {
                Some(cfg) => train::train_with(cfg, opts, hooks, &mut |_| {}),
                None => train::resume_with(opts, Some(total), hooks, &mut |_| {}),
            }
        });
        if let Some(bar) = &bar {
            bar.finish_and_clear();
        }
        self.predict_rng = live.borrow(py).predict_rng.borrow().clone();
        // Where an exception of the environment's stopped the training, it is raised as it
        // was, with a note of the step (Python 3.11's add_note; older Pythons go without).
        let at = match &result {
            Err(TrainError::EnvAt { step, call, .. }) => {
                Some(format!("sacmoe: raised at training step {step}, in {call}"))
            }
            _ => None,
        };
        let trained = result.map(|s| s.steps);
        // The model is what the folder's checkpoint holds, whatever stopped the training.
        if run_folder::has_checkpoint(&out) {
            let path = out.join(CHECKPOINT_FILE);
            let ckpt = Checkpoint::load(&path).map_err(value_error)?;
            let (sac, at, _) = agent_at(&ckpt, &path, self.dims(), self.device).map_err(train_error)?;
            self.sac = sac;
            self.steps = at;
            record_gymnasium(&out, &self.gymnasium)?;
        }
        if let Some(e) = slot.lock().ok().and_then(|mut s| s.take()) {
            if let Some(note) = at {
                let value = e.value(py);
                if value.hasattr("add_note")? {
                    value.call_method1("add_note", (note,))?;
                }
            }
            return Err(e);
        }
        trained.map_err(train_error)
    }

    /// Actions for observations `[n, obs_dim]`, in the action space's units: the policy's mean
    /// through tanh when `deterministic`, else a sample (from the model's own stream).
    fn predict<'py>(
        &mut self,
        py: Python<'py>,
        obs: PyReadonlyArray2<'py, f32>,
        deterministic: bool,
    ) -> PyResult<Bound<'py, PyArray2<f32>>> {
        predict_rows(py, &self.sac, self.obs.dim(), &self.act, obs, deterministic, &mut self.predict_rng)
    }

    /// Copies the run folder to `folder` (created; an existing run folder there is replaced).
    fn save(&self, folder: PathBuf) -> PyResult<()> {
        save_run(&self.run_dir(), &folder)
    }

    /// A model from a run folder (`save`'s, or one `sacmoe train` wrote): its config, seed,
    /// weights and step count; its spaces from meta.json's record, else from its environment.
    #[staticmethod]
    #[pyo3(signature = (folder, device, threads))]
    fn load(folder: PathBuf, device: &str, threads: usize) -> PyResult<Self> {
        if !run_folder::has_checkpoint(&folder) {
            return Err(value_error(format!(
                "{} has no {CHECKPOINT_FILE}: give a folder that SAC.save / SACMoE.save or `sacmoe train` wrote",
                folder.display()
            )));
        }
        let device = sacmoe_agent::device::parse_device(device).map_err(value_error)?;
        sacmoe_agent::device::set_threads(threads);
        let ckpt_path = folder.join(CHECKPOINT_FILE);
        let ckpt = Checkpoint::load(&ckpt_path).map_err(value_error)?;
        let raw = RawConfig::from_toml(&ckpt.header.config, &ckpt_path.display().to_string()).map_err(value_error)?;
        let meta: serde_json::Value = std::fs::read_to_string(folder.join("meta.json"))
            .ok()
            .and_then(|t| serde_json::from_str(&t).ok())
            .unwrap_or_default();
        let record = &meta["gymnasium"];
        let (obs, act, gymnasium) = match (
            space_from_record(record, "observation_low", "observation_high", f32::INFINITY),
            space_from_record(record, "action_low", "action_high", 0.0),
        ) {
            (Some(o), Some(a)) => (o, a, record.clone()),
            _ => {
                let env = run_folder::make_env(&raw).map_err(value_error)?;
                let (o, a) = (env.observation_space().clone(), env.action_space().clone());
                let rec = spaces_record(Some(raw.env.name.clone()), &o, &a, None);
                (o, a, rec)
            }
        };
        let work = work_dir()?;
        let run = work.path().join("run");
        copy_run(&folder, &run).map_err(|e| PyRuntimeError::new_err(format!("loading {}: {e}", folder.display())))?;
        let (sac, steps, seed) = agent_at(&ckpt, &ckpt_path, (obs.dim(), act.dim()), device).map_err(train_error)?;
        let contexts = gymnasium["contexts"].as_u64().map(|n| n as usize);
        Ok(Self {
            raw,
            work,
            seed,
            device,
            threads,
            obs,
            act,
            gymnasium,
            contexts,
            sac,
            steps,
            predict_rng: stream(seed, "predict"),
        })
    }

    /// Environment steps trained.
    #[getter]
    fn num_timesteps(&self) -> usize {
        self.steps
    }

    #[getter]
    fn seed(&self) -> u64 {
        self.seed
    }

    /// The run's config as `sacmoe train` reads it (TOML).
    #[getter]
    fn config_toml(&self) -> String {
        self.raw.to_toml()
    }

    /// The folder the model's trainings write (removed with the model).
    #[getter]
    fn run_folder(&self) -> PathBuf {
        self.run_dir()
    }

    /// The actor's parameters, `(name, float32 array of its shape)` in the store's order
    /// (`actor.0.weight`, ... for the MLP; `encoder.*`, `router.*`, `experts.0.*`,
    /// `experts.1.*`, `head.*` for the mixture), for `policy_torch()`.
    fn actor_state<'py>(&self, py: Python<'py>) -> PyResult<Vec<(String, Bound<'py, numpy::PyArrayDyn<f32>>)>> {
        actor_state(py, &self.sac)
    }

    /// The actor's `(mean, log_std)` (log_std clamped) for observations `[n, obs_dim]`: what
    /// `policy_torch()` is checked against.
    fn actor_outputs<'py>(&self, py: Python<'py>, obs: PyReadonlyArray2<'py, f32>) -> PyResult<ArrayPair<'py>> {
        let shape = obs.shape();
        if shape[1] != self.obs.dim() {
            return Err(value_error(format!(
                "observations of {} values; the model's have {}",
                shape[1],
                self.obs.dim()
            )));
        }
        let flat = obs.as_slice().map_err(value_error)?;
        let (mean, log_std) = tch::no_grad(|| {
            let x = tch::Tensor::from_slice(flat)
                .view([shape[0] as i64, shape[1] as i64])
                .to_kind(self.sac.kind)
                .to_device(self.sac.device);
            let out = self.sac.acting_policy().forward(&x, None);
            (sacmoe_agent::params::tensor_to_vec(&out.mean), sacmoe_agent::params::tensor_to_vec(&out.log_std))
        });
        let a = self.act.dim();
        Ok((
            PyArray1::from_vec(py, mean).reshape([shape[0], a])?,
            PyArray1::from_vec(py, log_std).reshape([shape[0], a])?,
        ))
    }

    /// The run's config as JSON (what `policy_torch()` builds the network from).
    #[getter]
    fn config_json(&self) -> PyResult<String> {
        serde_json::to_string(&self.raw).map_err(value_error)
    }

    /// The action space's bounds, `(low, high)`.
    #[getter]
    fn action_bounds(&self) -> (Vec<f32>, Vec<f32>) {
        bounds(&self.act)
    }

    /// `sac` or `sac-moe`.
    #[getter]
    fn algo(&self) -> &'static str {
        self.raw.algo.name()
    }

    #[getter]
    fn train_freq(&self) -> usize {
        self.raw.sac.train_freq
    }

    /// Steps between rows of progress.csv.
    #[getter]
    fn log_every(&self) -> usize {
        self.raw.train.log_every
    }

    /// The (observation, action) sizes.
    #[getter]
    fn dims(&self) -> (usize, usize) {
        (self.obs.dim(), self.act.dim())
    }
}

/// The reset seeds of the `n` episodes that `sacmoe eval --seed SEED` runs (episode i starts
/// from seed i of the list), so that an evaluation in Python meets the same episodes.
#[pyfunction]
fn eval_seeds(seed: u64, n: usize) -> Vec<u64> {
    let base = sacmoe_agent::eval::eval_seed_base(seed);
    (0..n).map(|i| sacmoe_agent::eval::episode_reset(None, base, i).0).collect()
}

#[pymodule]
fn _agents(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Model>()?;
    m.add_function(wrap_pyfunction!(eval_seeds, m)?)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
