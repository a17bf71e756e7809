//! A native teacher as a [`Teacher`]. The host owns the target (the manifest's `target`
//! field, default the goal), checks every proposal against the task box (a value outside it
//! or NaN is an error naming the plugin, not a task the env then rejects), and stores the
//! plugin's saved bytes in checkpoints as hex.
//!
//! `Teacher::observe` and `task_rejected` cannot fail; when the plugin's call does, the error is
//! kept and returned by the next [`Teacher::try_propose`] (the trainer's next call), so the run
//! stops at once with the plugin's message. A task that does not set the teacher's part (an
//! episode the trainer ran on another task) is not passed to the plugin.

use std::ffi::c_void;

use serde::{Deserialize, Serialize};

use super::{Origin, VTableHead, call_status, check_with, default_config, required, take_bytes};
use crate::env::TaskSpec;
use crate::error::{MocError, Result};
use crate::native::{NativeTarget, RawOutcome, RawString, RawTeacherInit, TeacherVTable};
use crate::registry::{PluginInfo, PluginKind};
use crate::space::BoxSpace;
use crate::teacher::{EpisodeOutcome, TaskTarget, Teacher, TeacherConfig, TeacherInit};

type Create =
    extern "C" fn(*const u8, usize, *const RawTeacherInit, *mut *mut c_void, *mut RawString) -> i32;
type Propose = extern "C" fn(*mut c_void, *mut f32, usize, *mut RawString) -> i32;
type Observe =
    extern "C" fn(*mut c_void, *const f32, usize, *const RawOutcome, *mut RawString) -> i32;
type Rejected = extern "C" fn(*mut c_void, *const f32, usize, *mut RawString) -> i32;
type Save = extern "C" fn(*mut c_void, *mut RawString, *mut RawString) -> i32;
type Load = extern "C" fn(*mut c_void, *const u8, usize, *mut RawString) -> i32;
type Check = extern "C" fn(*const u8, usize, *mut RawString) -> i32;

/// A checked teacher vtable: every required function pointer present.
#[derive(Clone)]
pub struct TeacherFactory {
    origin: Origin,
    check_config: Option<Check>,
    create: Create,
    propose: Propose,
    observe: Observe,
    task_rejected: Option<Rejected>,
    save: Save,
    load: Load,
    destroy: extern "C" fn(*mut c_void),
    free_string: extern "C" fn(RawString),
}

impl TeacherFactory {
    /// Checks a registered vtable (names, null pointers, default config).
    pub(crate) fn check(
        vt: &TeacherVTable,
        path: &str,
    ) -> std::result::Result<(PluginInfo, Self), String> {
        let head = VTableHead::check(
            PluginKind::Teacher,
            vt.name,
            vt.description,
            vt.free_string,
            path,
        )?;
        let at = |e: String| head.at(e);
        let free_string = head.free_string;
        let f = Self {
            origin: head.origin.clone(),
            check_config: vt.check_config,
            create: required(vt.create, "create").map_err(at)?,
            propose: required(vt.propose, "propose").map_err(at)?,
            observe: required(vt.observe, "observe").map_err(at)?,
            task_rejected: vt.task_rejected,
            save: required(vt.save, "save").map_err(at)?,
            load: required(vt.load, "load").map_err(at)?,
            destroy: required(vt.destroy, "destroy").map_err(at)?,
            free_string,
        };
        let default = required(vt.default_config, "default_config").map_err(at)?;
        let mut host_fields = serde_json::Map::new();
        host_fields.insert("target".into(), "goal".into());
        let config =
            default_config(default, free_string, &head.origin.name, host_fields).map_err(at)?;
        Ok((head.info(config), f))
    }

    /// Checks a config's fields with the plugin's `check_config` (if it has one).
    pub(crate) fn check_config(&self, config: &serde_json::Value) -> Result<()> {
        check_with(self.check_config, self.free_string, &self.origin, config)
    }

    fn call(&self, what: &str, code: i32, err: RawString) -> Result<()> {
        call_status(code, self.free_string, err)
            .map_err(|e| self.origin.error(format!("{what}: {e}")))
    }
}

/// A native teacher's config after [`crate::registry::typed_config`]: the plugin's name, the
/// host's `target` and the plugin's own fields.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NativeTeacherConfig {
    /// Registered name of the native teacher.
    pub name: String,
    /// Which part of the task the teacher proposes (default: the goal).
    #[serde(default)]
    pub target: TaskTarget,
    /// The plugin's config fields.
    pub config: serde_json::Value,
}

#[typetag::serde(name = "native")]
impl TeacherConfig for NativeTeacherConfig {
    fn build(&self, init: &TeacherInit) -> Result<Box<dyn Teacher>> {
        let super::NativeFactory::Teacher(f) = super::factory(PluginKind::Teacher, &self.name)?
        else {
            unreachable!("factory() filters by kind")
        };
        let space = self.target.space(&init.env)?.clone();
        if !space.is_bounded() {
            return Err(f.origin.error(format!(
                "the task box must be bounded, env `{}` has low {:?} high {:?}",
                init.env.name, space.low, space.high
            )));
        }
        let feasible = self.target.get(&init.feasible_task).map(<[f32]>::to_vec);
        let spec = serde_json::to_vec(&init.env).expect("EnvSpec serialises");
        let raw = RawTeacherInit {
            low: space.low.as_ptr(),
            high: space.high.as_ptr(),
            dim: space.dim(),
            target: NativeTarget::from(self.target) as u32,
            seed: init.seed,
            feasible: feasible.as_ref().map_or(std::ptr::null(), |v| v.as_ptr()),
            env_spec: spec.as_ptr(),
            env_spec_len: spec.len(),
        };
        let config = serde_json::to_vec(&self.config).expect("JSON value serialises");
        let mut handle: *mut c_void = std::ptr::null_mut();
        let mut err = RawString::empty();
        let code = (f.create)(config.as_ptr(), config.len(), &raw, &mut handle, &mut err);
        f.call("create", code, err)?;
        if handle.is_null() {
            return Err(f.origin.error("create returned a null handle"));
        }
        Ok(Box::new(NativeTeacherInstance {
            factory: f,
            handle,
            target: self.target,
            space,
            fault: None,
        }))
    }
}

/// A live native teacher.
struct NativeTeacherInstance {
    factory: TeacherFactory,
    handle: *mut c_void,
    target: TaskTarget,
    space: BoxSpace,
    /// The first failure of a call that cannot return it (observe, task_rejected).
    fault: Option<MocError>,
}

// SAFETY: the ABI lets a handle move between threads (Rust plugins' `NativeTeacher: Send`);
// the host uses it from one thread at a time (`&mut self` or owned; `save` reads only).
unsafe impl Send for NativeTeacherInstance {}

impl Drop for NativeTeacherInstance {
    fn drop(&mut self) {
        (self.factory.destroy)(self.handle);
    }
}

/// The state a native teacher puts into checkpoints.
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct SavedState {
    /// Registered name (a checkpoint of another teacher is refused).
    native_teacher: String,
    /// The plugin's bytes, as lowercase hex.
    state_hex: String,
}

fn to_hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn from_hex(s: &str) -> std::result::Result<Vec<u8>, String> {
    if !s.len().is_multiple_of(2) {
        return Err("odd hex length".into());
    }
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&s[i..i + 2], 16).map_err(|e| e.to_string()))
        .collect()
}

impl NativeTeacherInstance {
    /// The teacher's part of `task`; `None` when the task does not set it (an episode the
    /// trainer ran on another task, which tells this teacher nothing about its box).
    fn task_vector<'a>(&self, task: &'a TaskSpec, what: &str) -> Result<Option<&'a [f32]>> {
        let Some(x) = self.target.get(task) else {
            return Ok(None);
        };
        if x.len() != self.space.dim() {
            return Err(self.factory.origin.error(format!(
                "{what}: the task has {} values, the box {}",
                x.len(),
                self.space.dim()
            )));
        }
        Ok(Some(x))
    }

    fn observe_checked(&mut self, task: &TaskSpec, outcome: &EpisodeOutcome) -> Result<()> {
        let Some(x) = self.task_vector(task, "observe")? else {
            return Ok(());
        };
        let raw = RawOutcome {
            episode_return: outcome.episode_return,
            fractional_success: outcome.fractional_success,
            success: outcome.success.into(),
            length: outcome.length as u64,
            final_obs: outcome.final_obs.as_ptr(),
            final_obs_len: outcome.final_obs.len(),
            achieved_goal: outcome.achieved_goal.as_ptr(),
            achieved_goal_len: outcome.achieved_goal.len(),
        };
        let mut err = RawString::empty();
        let code = (self.factory.observe)(self.handle, x.as_ptr(), x.len(), &raw, &mut err);
        self.factory.call("observe", code, err)
    }

    fn rejected_checked(&mut self, task: &TaskSpec) -> Result<()> {
        let Some(f) = self.factory.task_rejected else {
            return Ok(());
        };
        let Some(x) = self.task_vector(task, "task_rejected")? else {
            return Ok(());
        };
        let mut err = RawString::empty();
        let code = f(self.handle, x.as_ptr(), x.len(), &mut err);
        self.factory.call("task_rejected", code, err)
    }

    fn keep(&mut self, r: Result<()>) {
        if let Err(e) = r
            && self.fault.is_none()
        {
            self.fault = Some(e);
        }
    }
}

impl Teacher for NativeTeacherInstance {
    /// Panics with the plugin's error on a fault; the trainer calls [`Teacher::try_propose`].
    fn propose(&mut self) -> TaskSpec {
        match self.try_propose() {
            Ok(t) => t,
            Err(e) => panic!("{e}"),
        }
    }

    fn try_propose(&mut self) -> Result<TaskSpec> {
        if let Some(e) = self.fault.clone() {
            return Err(e);
        }
        let mut x = vec![f32::NAN; self.space.dim()];
        let mut err = RawString::empty();
        let code = (self.factory.propose)(self.handle, x.as_mut_ptr(), x.len(), &mut err);
        self.factory.call("propose", code, err)?;
        let field = match self.target {
            TaskTarget::Goal => "proposed goal",
            TaskTarget::InitialState => "proposed initial_state",
        };
        if let Err(e) = self.space.check(field, &x) {
            let e = self.factory.origin.error(e);
            self.fault = Some(e.clone());
            return Err(e);
        }
        Ok(self.target.task(x))
    }

    fn observe(&mut self, task: &TaskSpec, outcome: &EpisodeOutcome) {
        let r = self.observe_checked(task, outcome);
        self.keep(r);
    }

    fn task_rejected(&mut self, task: &TaskSpec) {
        let r = self.rejected_checked(task);
        self.keep(r);
    }

    fn save(&self) -> Result<serde_json::Value> {
        if let Some(e) = &self.fault {
            return Err(e.clone());
        }
        let mut out = RawString::empty();
        let mut err = RawString::empty();
        let code = (self.factory.save)(self.handle, &mut out, &mut err);
        let bytes = take_bytes(self.factory.free_string, out);
        self.factory.call("save", code, err)?;
        crate::teacher::save_state(&SavedState {
            native_teacher: self.factory.origin.name.clone(),
            state_hex: to_hex(&bytes),
        })
    }

    fn load(&mut self, state: serde_json::Value) -> Result<()> {
        let saved: SavedState = crate::teacher::load_state(state)?;
        if saved.native_teacher != self.factory.origin.name {
            return Err(self.factory.origin.error(format!(
                "load: the checkpoint holds the state of native teacher `{}`",
                saved.native_teacher
            )));
        }
        let bytes = from_hex(&saved.state_hex)
            .map_err(|e| self.factory.origin.error(format!("load: state_hex: {e}")))?;
        let mut err = RawString::empty();
        let code = (self.factory.load)(self.handle, bytes.as_ptr(), bytes.len(), &mut err);
        self.factory.call("load", code, err)?;
        self.fault = None;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hex_round_trips_and_rejects_garbage() {
        let bytes = vec![0u8, 1, 127, 128, 255];
        assert_eq!(from_hex(&to_hex(&bytes)).unwrap(), bytes);
        assert!(from_hex("abc").is_err());
        assert!(from_hex("zz").is_err());
    }
}
