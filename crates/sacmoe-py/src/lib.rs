//! `sacmoe._sacmoe`: our environments, stepped in Rust, for the Python package `sacmoe`
//! (`python/sacmoe`, which wraps these classes as Gymnasium environments).
//!
//! - `RustEnv(name, contexts=None, observation=None, config=None)`: one environment, built as
//!   `sacmoe train` builds it (the same wrappers: order enforcing, finiteness, time limit,
//!   episode statistics) from a `[env]` config given as `{"env.racetrack.v_ref": 10.0, ...}`.
//! - `RustVecEnv(n, ..., same_step=False)`: `n` of them stepped in one call with the GIL
//!   released. Next-step autoreset (Gymnasium 1.x's default): the step after an episode's last
//!   one resets that environment (its action is ignored) and returns the first observation
//!   with reward 0. Same-step autoreset (`same_step=True`, what stable-baselines3's `VecEnv`
//!   does): an episode's last step resets at once, returns the new episode's first
//!   observation, and puts the last one in the infos' `final_obs` (mask `_final_obs`).
//!
//! Errors (unknown names and keys, bad layouts, wrong action sizes, NaN actions) raise
//! `ValueError` with the CLI's message; a Rust panic becomes pyo3's `PanicException`.

use numpy::{PyArray1, PyArray2, PyArray3, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyFloat, PyInt, PyList, PyString};

use sacmoe_core::config::{EnvConfig, RawConfig};
use sacmoe_core::{Env, Info, ResetOptions, Step};
use sacmoe_envs::contexts::ContextSet;

fn value_error(e: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(e.to_string())
}

/// A Python value as a TOML literal for a `--set key=value` override.
fn toml_literal(key: &str, v: &Bound<'_, PyAny>) -> PyResult<String> {
    if v.is_instance_of::<PyBool>() {
        return Ok(v.extract::<bool>()?.to_string());
    }
    if v.is_instance_of::<PyInt>() {
        return Ok(v.extract::<i64>()?.to_string());
    }
    if v.is_instance_of::<PyFloat>() {
        let x = v.extract::<f64>()?;
        // Debug prints a float so that it reads back exactly, with a decimal point.
        return Ok(format!("{x:?}"));
    }
    if v.is_instance_of::<PyString>() {
        return Ok(serde_json::to_string(&v.extract::<String>()?).unwrap_or_default());
    }
    if let Ok(list) = v.cast::<PyList>() {
        let items: PyResult<Vec<String>> = list.iter().map(|x| toml_literal(key, &x)).collect();
        return Ok(format!("[{}]", items?.join(", ")));
    }
    Err(pyo3::exceptions::PyTypeError::new_err(format!(
        "config[{key:?}]: {} is not a bool, int, float, str or list",
        v.get_type().name()?
    )))
}

/// The `[env]` config of a Python `make`: the environment's name, its contexts and
/// observation, then every `config` key, validated as `sacmoe train` validates a config.
fn env_config(
    name: &str,
    contexts: Option<&str>,
    observation: Option<&str>,
    config: Option<&Bound<'_, PyDict>>,
) -> PyResult<EnvConfig> {
    let mut sets = vec![format!("env.name={name:?}")];
    let walker2d = EnvConfig { name: name.to_string(), ..EnvConfig::default() }.is_walker2d();
    let racetrack = sacmoe_envs::racetrack_id(name).is_some();
    if let Some(spec) = contexts {
        let key = if walker2d {
            "env.walker2d.contexts"
        } else if racetrack {
            "env.racetrack.contexts"
        } else {
            return Err(value_error(format!(
                "{name} has no friction contexts (the racetracks and walker2d have): leave contexts out"
            )));
        };
        sets.push(format!("{key}={spec:?}"));
    }
    if let Some(obs) = observation {
        if !racetrack {
            return Err(value_error(format!("{name} has one observation; `observation` is for the racetracks")));
        }
        sets.push(format!("env.racetrack.observation={obs:?}"));
    }
    if let Some(dict) = config {
        for (k, v) in dict.iter() {
            let key: String = k.extract()?;
            let key = if key.starts_with("env.") { key } else { format!("env.{key}") };
            sets.push(format!("{key}={}", toml_literal(&key, &v)?));
        }
    }
    let raw = RawConfig::default().with_overrides(&sets).map_err(value_error)?;
    Ok(raw.validate().map_err(value_error)?.raw.env)
}

/// A boxed environment that may move between threads and be read from several.
struct SendEnv(Box<dyn Env>);
// SAFETY: every environment here owns plain data (the racetrack, bicycle, pendulum) or
// MuJoCo's `mjModel` / `mjData`, heap structures with no thread affinity, so moving one to
// another thread is sound. Each is reached through one Python object, whose borrow flag pyo3
// checks: `&mut` access (reset, step) is exclusive.
unsafe impl Send for SendEnv {}
// SAFETY: shared access only calls the `&self` methods of `Env` (spaces, reward-term names,
// the episode limit), which read fields and never mutate, so concurrent readers are sound.
unsafe impl Sync for SendEnv {}

/// What `render()` draws: the track, the context's segments and the car's trail and heading
/// since the reset (read from the environment's saved state after each step).
struct View {
    track: sacmoe_envs::racetrack::track::Track,
    width: u32,
    segments: Vec<sacmoe_core::env::Segment>,
    trail: Vec<[f64; 2]>,
    yaw: f64,
}

impl View {
    /// Records the car's pose (and, at a reset, the context) from the environment's state.
    fn record(&mut self, env: &dyn Env, reset: bool) {
        let state = env.save_state();
        // The wrappers nest the racetrack's state under "env" keys; its own is under "st".
        let mut v = &state;
        while v.get("st").is_none() {
            match v.get("env") {
                Some(inner) => v = inner,
                None => return,
            }
        }
        let st = &v["st"];
        if reset {
            self.trail.clear();
            self.segments = serde_json::from_value(st["context"]["segments"].clone()).unwrap_or_default();
        }
        let car = &st["car"];
        if let (Some(x), Some(y)) = (car["x"].as_f64(), car["y"].as_f64()) {
            self.trail.push([x, y]);
            self.yaw = car["yaw"].as_f64().unwrap_or(0.0);
        }
    }
}

/// One environment and the finite context set its `reset(context=k)` draws from.
struct Core {
    env: SendEnv,
    contexts: Option<ContextSet>,
    /// Why `reset(context=k)` cannot pick, when it cannot.
    no_contexts: String,
    /// Resets so far: the stream of a `context=k` draw without a seed.
    resets: u64,
    /// With rendering on (racetracks only).
    view: Option<View>,
}

impl Core {
    fn new(cfg: &EnvConfig) -> PyResult<Self> {
        let env = sacmoe_envs::make_env(cfg).map_err(value_error)?;
        let contexts = sacmoe_envs::finite_contexts(cfg).map_err(value_error)?;
        let no_contexts = if cfg.is_walker2d() || sacmoe_envs::racetrack_id(&cfg.name).is_some() {
            let spec = if cfg.is_walker2d() { &cfg.walker2d.contexts } else { &cfg.racetrack.contexts };
            format!(
                "options['context']: {spec} draws a new context at every reset and has no numbered ones; \
                 give contexts= a finite set (e.g. track1-train, walker-train) to pick from"
            )
        } else {
            format!("options['context']: {} has no friction contexts", cfg.name)
        };
        Ok(Self { env: SendEnv(env), contexts, no_contexts, resets: 0, view: None })
    }

    fn reset(&mut self, seed: Option<u64>, context: Option<usize>) -> Result<(Vec<f32>, Info), String> {
        let mut options = ResetOptions::default();
        if let Some(k) = context {
            let set = self.contexts.as_ref().ok_or_else(|| self.no_contexts.clone())?;
            let n = set.len().unwrap_or(0);
            if k >= n {
                return Err(format!("context {k} is out of range: {} has {n} contexts (0..{n})", set.name()));
            }
            let mut rng = sacmoe_core::seed::stream(seed.unwrap_or(self.resets), "python-context");
            options.context = Some(set.draw(Some(k), &mut rng));
        }
        self.resets += 1;
        let out = self.env.0.reset(seed, &options).map_err(|e| e.to_string())?;
        if let Some(view) = &mut self.view {
            view.record(&*self.env.0, true);
        }
        Ok(out)
    }

    fn step(&mut self, action: &[f32]) -> Result<Step, String> {
        let s = self.env.0.step(action).map_err(|e| e.to_string())?;
        if let Some(view) = &mut self.view {
            view.record(&*self.env.0, false);
        }
        Ok(s)
    }
}

/// The info dict of one step: the reward terms by name, the mode under the agent, the
/// context id, and at an episode's end `episode` (`r`, `l`) and `metrics` (laps, ...).
fn info_dict<'py>(py: Python<'py>, env: &dyn Env, info: &Info) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    let terms = PyDict::new(py);
    for (name, v) in env.reward_terms().iter().zip(&info.terms) {
        terms.set_item(*name, *v)?;
    }
    d.set_item("terms", terms)?;
    d.set_item("mode", info.mode)?;
    d.set_item("context_id", info.context_id)?;
    if let Some(e) = &info.episode {
        let ep = PyDict::new(py);
        ep.set_item("r", e.ret)?;
        ep.set_item("l", e.len)?;
        d.set_item("episode", ep)?;
        let metrics = PyDict::new(py);
        for (k, v) in &e.metrics {
            metrics.set_item(k, *v)?;
        }
        d.set_item("metrics", metrics)?;
    }
    Ok(d)
}

type StepTuple<'py> = (Bound<'py, PyArray1<f32>>, f64, bool, bool, Bound<'py, PyDict>);

#[pyclass(module = "sacmoe._sacmoe")]
struct RustEnv {
    core: Core,
    /// The config it was built from, a `[env]` section as `sacmoe train` reads it.
    cfg: EnvConfig,
}

#[pymethods]
impl RustEnv {
    /// `render_width`: record the car's trail for `render()` (racetracks only).
    #[new]
    #[pyo3(signature = (name, contexts=None, observation=None, config=None, render_width=None))]
    fn new(
        name: &str,
        contexts: Option<&str>,
        observation: Option<&str>,
        config: Option<&Bound<'_, PyDict>>,
        render_width: Option<u32>,
    ) -> PyResult<Self> {
        let cfg = env_config(name, contexts, observation, config)?;
        let mut core = Core::new(&cfg)?;
        if let Some(width) = render_width {
            let id = sacmoe_envs::racetrack_id(name)
                .ok_or_else(|| value_error(format!("{name} cannot be rendered from Python (the racetracks can)")))?;
            if !(100..=4000).contains(&width) {
                return Err(value_error(format!("render width {width}: use 100 to 4000 pixels")));
            }
            core.view = Some(View { track: id.track(), width, segments: Vec::new(), trail: Vec::new(), yaw: 0.0 });
        }
        Ok(Self { core, cfg })
    }

    /// The environment's config as a sacmoe config file (its `[env]` section; the rest the
    /// defaults), so that a run trained on it from Python is one `sacmoe eval` can read.
    fn config_toml(&self) -> String {
        RawConfig { env: self.cfg.clone(), ..RawConfig::default() }.to_toml()
    }

    /// The complete state (dynamics, generator, step counters, the context draws) as JSON, for
    /// an exact resume of a training on it.
    fn save_state(&self) -> String {
        serde_json::json!({ "env": self.core.env.0.save_state(), "resets": self.core.resets }).to_string()
    }

    fn load_state(&mut self, state: &str) -> PyResult<()> {
        let v: serde_json::Value = serde_json::from_str(state).map_err(value_error)?;
        let resets = v["resets"].as_u64().ok_or_else(|| value_error("the state has no `resets` count"))?;
        self.core.env.0.load_state(&v["env"]).map_err(value_error)?;
        self.core.resets = resets;
        Ok(())
    }

    /// The track view of the episode so far: `uint8 [height, width, 3]`.
    fn render<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray3<u8>>> {
        let view = self.core.view.as_ref().ok_or_else(|| value_error("render() needs render_mode=\"rgb_array\""))?;
        let (pixels, h, w) = sacmoe_render::frame_rgb(&view.track, &view.segments, &view.trail, view.yaw, view.width)
            .map_err(value_error)?;
        let flat = PyArray1::from_vec(py, pixels);
        flat.reshape([h as usize, w as usize, 3])
    }

    /// (obs_low, obs_high, act_low, act_high), float32 arrays.
    fn spaces<'py>(&self, py: Python<'py>) -> [Bound<'py, PyArray1<f32>>; 4] {
        spaces(py, &*self.core.env.0)
    }

    #[getter]
    fn reward_terms(&self) -> Vec<String> {
        self.core.env.0.reward_terms().iter().map(|s| s.to_string()).collect()
    }

    /// The number of contexts `reset(context=k)` picks from (None: no finite set).
    #[getter]
    fn n_contexts(&self) -> Option<usize> {
        self.core.contexts.as_ref().and_then(ContextSet::len)
    }

    #[getter]
    fn max_episode_steps(&self) -> Option<usize> {
        self.core.env.0.max_episode_steps()
    }

    #[pyo3(signature = (seed=None, context=None))]
    fn reset<'py>(
        &mut self,
        py: Python<'py>,
        seed: Option<u64>,
        context: Option<usize>,
    ) -> PyResult<(Bound<'py, PyArray1<f32>>, Bound<'py, PyDict>)> {
        let (obs, info) = self.core.reset(seed, context).map_err(value_error)?;
        Ok((PyArray1::from_vec(py, obs), info_dict(py, &*self.core.env.0, &info)?))
    }

    fn step<'py>(&mut self, py: Python<'py>, action: PyReadonlyArray1<'py, f32>) -> PyResult<StepTuple<'py>> {
        let s = self.core.step(action.as_slice().map_err(value_error)?).map_err(value_error)?;
        let info = info_dict(py, &*self.core.env.0, &s.info)?;
        Ok((PyArray1::from_vec(py, s.obs), s.reward, s.terminated, s.truncated, info))
    }
}

fn spaces<'py>(py: Python<'py>, env: &dyn Env) -> [Bound<'py, PyArray1<f32>>; 4] {
    let (o, a) = (env.observation_space(), env.action_space());
    [o.low(), o.high(), a.low(), a.high()].map(|v| PyArray1::from_slice(py, v))
}

/// What one sub-environment's step left, for the vector env's arrays.
struct Slot {
    obs: Vec<f32>,
    reward: f64,
    terminated: bool,
    truncated: bool,
    info: Info,
    /// Same-step autoreset: the observation the episode ended on.
    final_obs: Option<Vec<f32>>,
}

impl Slot {
    fn reset((obs, info): (Vec<f32>, Info)) -> Self {
        Slot { obs, reward: 0.0, terminated: false, truncated: false, info, final_obs: None }
    }
}

#[pyclass(module = "sacmoe._sacmoe")]
struct RustVecEnv {
    cores: Vec<Core>,
    /// Next-step autoreset: sub-environments whose episode ended at the last step.
    ended: Vec<bool>,
    same_step: bool,
}

type VecStep<'py> = (
    Bound<'py, PyArray2<f32>>,
    Bound<'py, PyArray1<f64>>,
    Bound<'py, PyArray1<bool>>,
    Bound<'py, PyArray1<bool>>,
    Bound<'py, PyDict>,
);

#[pymethods]
impl RustVecEnv {
    #[new]
    #[pyo3(signature = (num_envs, name, contexts=None, observation=None, config=None, same_step=false))]
    fn new(
        num_envs: usize,
        name: &str,
        contexts: Option<&str>,
        observation: Option<&str>,
        config: Option<&Bound<'_, PyDict>>,
        same_step: bool,
    ) -> PyResult<Self> {
        if num_envs == 0 {
            return Err(value_error("num_envs must be at least 1"));
        }
        let cfg = env_config(name, contexts, observation, config)?;
        let cores = (0..num_envs).map(|_| Core::new(&cfg)).collect::<PyResult<Vec<_>>>()?;
        Ok(Self { cores, ended: vec![false; num_envs], same_step })
    }

    fn spaces<'py>(&self, py: Python<'py>) -> [Bound<'py, PyArray1<f32>>; 4] {
        spaces(py, &*self.cores[0].env.0)
    }

    #[getter]
    fn reward_terms(&self) -> Vec<String> {
        self.cores[0].env.0.reward_terms().iter().map(|s| s.to_string()).collect()
    }

    /// Resets every sub-environment; with a seed, sub-environment i gets `seed + i`.
    #[pyo3(signature = (seed=None))]
    fn reset<'py>(
        &mut self,
        py: Python<'py>,
        seed: Option<u64>,
    ) -> PyResult<(Bound<'py, PyArray2<f32>>, Bound<'py, PyDict>)> {
        let cores = &mut self.cores;
        let slots: Result<Vec<Slot>, String> = py.detach(|| {
            cores
                .iter_mut()
                .enumerate()
                .map(|(i, c)| c.reset(seed.map(|s| s + i as u64), None).map(Slot::reset))
                .collect()
        });
        let slots = slots.map_err(value_error)?;
        self.ended.iter_mut().for_each(|e| *e = false);
        let (obs, _, _, _, infos) = self.arrays(py, slots)?;
        Ok((obs, infos))
    }

    /// Steps every sub-environment with its row of `actions [N, A]`; a sub-environment whose
    /// episode ended at the previous step is reset instead (next-step autoreset).
    fn step<'py>(&mut self, py: Python<'py>, actions: PyReadonlyArray2<'py, f32>) -> PyResult<VecStep<'py>> {
        let shape = actions.as_array().shape().to_vec();
        let act_dim = self.cores[0].env.0.action_space().dim();
        if shape != [self.cores.len(), act_dim] {
            return Err(value_error(format!(
                "actions have shape {shape:?}, the vector env takes ({}, {act_dim})",
                self.cores.len()
            )));
        }
        let flat = actions.as_slice().map_err(value_error)?;
        let (cores, ended, same_step) = (&mut self.cores, &mut self.ended, self.same_step);
        let slots: Result<Vec<Slot>, String> = py.detach(|| {
            cores
                .iter_mut()
                .zip(ended.iter_mut())
                .enumerate()
                .map(|(i, (c, ended))| {
                    if *ended {
                        *ended = false;
                        return c.reset(None, None).map(Slot::reset);
                    }
                    let s = c.step(&flat[i * act_dim..(i + 1) * act_dim]).map_err(|e| format!("env {i}: {e}"))?;
                    let mut slot = Slot {
                        obs: s.obs,
                        reward: s.reward,
                        terminated: s.terminated,
                        truncated: s.truncated,
                        info: s.info,
                        final_obs: None,
                    };
                    if s.terminated || s.truncated {
                        if same_step {
                            let (obs, _) = c.reset(None, None)?;
                            slot.final_obs = Some(std::mem::replace(&mut slot.obs, obs));
                        } else {
                            *ended = true;
                        }
                    }
                    Ok(slot)
                })
                .collect()
        });
        self.arrays(py, slots.map_err(value_error)?)
    }
}

impl RustVecEnv {
    /// The slots as Gymnasium vector arrays; the infos as Gymnasium's vector info dict (each
    /// key an array over the sub-environments, `_key` the mask of those that have it).
    fn arrays<'py>(&self, py: Python<'py>, slots: Vec<Slot>) -> PyResult<VecStep<'py>> {
        let n = slots.len();
        let env = &*self.cores[0].env.0;
        let obs = rows(py, slots.iter().map(|s| &s.obs))?;
        let rewards = PyArray1::from_vec(py, slots.iter().map(|s| s.reward).collect());
        let terminated = PyArray1::from_vec(py, slots.iter().map(|s| s.terminated).collect());
        let truncated = PyArray1::from_vec(py, slots.iter().map(|s| s.truncated).collect());
        let infos = PyDict::new(py);
        let all = PyArray1::from_vec(py, vec![true; n]);
        let terms = PyDict::new(py);
        for (j, name) in env.reward_terms().iter().enumerate() {
            let v: Vec<f64> = slots.iter().map(|s| s.info.terms.get(j).copied().unwrap_or(f64::NAN)).collect();
            terms.set_item(*name, PyArray1::from_vec(py, v))?;
            terms.set_item(format!("_{name}"), &all)?;
        }
        infos.set_item("terms", terms)?;
        infos.set_item("_terms", &all)?;
        let masked = |get: &dyn Fn(&Slot) -> Option<f64>| -> (Vec<f64>, Vec<bool>) {
            slots.iter().map(|s| get(s).map_or((f64::NAN, false), |v| (v, true))).unzip()
        };
        for (key, get) in [
            ("mode", &(|s: &Slot| s.info.mode) as &dyn Fn(&Slot) -> Option<f64>),
            ("context_id", &|s: &Slot| s.info.context_id.map(|c| c as f64)),
        ] {
            let (v, m) = masked(get);
            if m.iter().any(|&b| b) {
                infos.set_item(key, PyArray1::from_vec(py, v))?;
                infos.set_item(format!("_{key}"), PyArray1::from_vec(py, m))?;
            }
        }
        let ended: Vec<bool> = slots.iter().map(|s| s.info.episode.is_some()).collect();
        if ended.iter().any(|&b| b) {
            let ended_mask = PyArray1::from_vec(py, ended.clone());
            let episode = PyDict::new(py);
            let (r, _) = masked(&|s: &Slot| s.info.episode.as_ref().map(|e| e.ret));
            let (l, _) = masked(&|s: &Slot| s.info.episode.as_ref().map(|e| e.len as f64));
            episode.set_item("r", PyArray1::from_vec(py, r))?;
            episode.set_item("_r", &ended_mask)?;
            episode.set_item("l", PyArray1::from_vec(py, l))?;
            episode.set_item("_l", &ended_mask)?;
            infos.set_item("episode", episode)?;
            infos.set_item("_episode", &ended_mask)?;
            let metrics = PyDict::new(py);
            let names: Vec<String> = slots
                .iter()
                .find_map(|s| s.info.episode.as_ref())
                .map(|e| e.metrics.iter().map(|(k, _)| k.clone()).collect())
                .unwrap_or_default();
            for name in &names {
                let (v, _) = masked(&|s: &Slot| s.info.episode.as_ref().and_then(|e| e.metric(name)));
                metrics.set_item(name, PyArray1::from_vec(py, v))?;
                metrics.set_item(format!("_{name}"), &ended_mask)?;
            }
            infos.set_item("metrics", metrics)?;
            infos.set_item("_metrics", &ended_mask)?;
        }
        if slots.iter().any(|s| s.final_obs.is_some()) {
            infos.set_item("final_obs", rows(py, slots.iter().map(|s| s.final_obs.as_ref().unwrap_or(&s.obs)))?)?;
            let mask: Vec<bool> = slots.iter().map(|s| s.final_obs.is_some()).collect();
            infos.set_item("_final_obs", PyArray1::from_vec(py, mask))?;
        }
        Ok((obs, rewards, terminated, truncated, infos))
    }
}

/// Equal-length rows as one `[N, len]` array, copied once.
fn rows<'py, 'a>(
    py: Python<'py>,
    rows: impl ExactSizeIterator<Item = &'a Vec<f32>>,
) -> PyResult<Bound<'py, PyArray2<f32>>> {
    let n = rows.len();
    let flat: Vec<f32> = rows.flat_map(|r| r.iter().copied()).collect();
    let cols = flat.len().checked_div(n).unwrap_or(0);
    PyArray1::from_vec(py, flat).reshape([n, cols])
}

/// The environment names this build knows (Walker2d only when built with MuJoCo).
#[pyfunction]
fn env_names() -> Vec<&'static str> {
    sacmoe_envs::NAMES.to_vec()
}

#[pymodule]
fn _sacmoe(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<RustEnv>()?;
    m.add_class::<RustVecEnv>()?;
    m.add_function(wrap_pyfunction!(env_names, m)?)?;
    m.add("MUJOCO", cfg!(feature = "mujoco"))?;
    Ok(())
}
