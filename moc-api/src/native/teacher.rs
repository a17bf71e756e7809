//! Native teachers: propose a point of the task box, learn from episode outcomes, save and load
//! their whole state as bytes. The host adapts them to [`crate::Teacher`]: it owns the choice
//! of target (goal or initial state, the manifest's `target` field), checks every proposal
//! against the box, and stores the saved bytes in checkpoints.

use std::ffi::{CStr, c_char, c_void};

use serde::{Deserialize, Serialize};

use super::RawString;
use super::ffi;
use crate::env::EnvSpec;
use crate::space::BoxSpace;
use crate::teacher::{EpisodeOutcome, TaskTarget};

/// Which part of the task a native teacher proposes (crosses the ABI as `u32`).
#[repr(u32)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NativeTarget {
    /// The goal.
    Goal = 0,
    /// The initial state.
    InitialState = 1,
}

impl TryFrom<u32> for NativeTarget {
    type Error = String;
    fn try_from(v: u32) -> Result<Self, String> {
        match v {
            0 => Ok(Self::Goal),
            1 => Ok(Self::InitialState),
            _ => Err(format!(
                "target {v} is not one of 0 (goal), 1 (initial-state)"
            )),
        }
    }
}

impl From<TaskTarget> for NativeTarget {
    fn from(t: TaskTarget) -> Self {
        match t {
            TaskTarget::Goal => Self::Goal,
            TaskTarget::InitialState => Self::InitialState,
        }
    }
}

impl From<NativeTarget> for TaskTarget {
    fn from(t: NativeTarget) -> Self {
        match t {
            NativeTarget::Goal => Self::Goal,
            NativeTarget::InitialState => Self::InitialState,
        }
    }
}

/// What a teacher is created for, as it crosses the ABI.
#[repr(C)]
pub struct RawTeacherInit {
    /// Lower bounds of the task box (`dim` values, all finite).
    pub low: *const f32,
    /// Upper bounds of the task box (`dim` values, all finite).
    pub high: *const f32,
    /// Dimension of the task box.
    pub dim: usize,
    /// A [`NativeTarget`] value: which part of the task the box is.
    pub target: u32,
    /// Seed of every random draw of the teacher.
    pub seed: u64,
    /// A feasible point of the box (`dim` values), or null when none is known.
    pub feasible: *const f32,
    /// The env's spec as JSON (for teachers that want more than the box).
    pub env_spec: *const u8,
    /// Length of `env_spec` in bytes.
    pub env_spec_len: usize,
}

/// What a teacher is created for, typed (the Rust side of [`RawTeacherInit`]).
#[derive(Clone, Debug, PartialEq)]
pub struct NativeTeacherInit {
    /// The box proposals must lie in.
    pub task_box: BoxSpace,
    /// Which part of the task the box is.
    pub target: TaskTarget,
    /// Seed of every random draw of the teacher.
    pub seed: u64,
    /// A feasible point of the box, when known.
    pub feasible: Option<Vec<f32>>,
    /// The env's spec.
    pub env: EnvSpec,
}

/// An episode outcome as it crosses the ABI.
#[repr(C)]
pub struct RawOutcome {
    /// Sum of environment rewards over the episode.
    pub episode_return: f32,
    /// Fractional success at the last step.
    pub fractional_success: f32,
    /// 1 when the episode ended solved, else 0.
    pub success: u32,
    /// Number of steps taken.
    pub length: u64,
    /// Final observation (`final_obs_len` values).
    pub final_obs: *const f32,
    /// Length of `final_obs`.
    pub final_obs_len: usize,
    /// Achieved goal at the last step (`achieved_goal_len` values).
    pub achieved_goal: *const f32,
    /// Length of `achieved_goal`.
    pub achieved_goal_len: usize,
}

/// The C vtable of a native teacher factory. `check_config` and `task_rejected` may be null;
/// every other function pointer is required.
#[repr(C)]
pub struct TeacherVTable {
    /// Registered name (NUL-terminated, static).
    pub name: *const c_char,
    /// One-line description (NUL-terminated, static).
    pub description: *const c_char,
    /// Writes the default config as a JSON object into `out`; on failure `out` holds the error.
    pub default_config: Option<extern "C" fn(out: *mut RawString) -> i32>,
    /// Checks a JSON config without creating anything (null: checked at create only).
    pub check_config:
        Option<extern "C" fn(config: *const u8, len: usize, err: *mut RawString) -> i32>,
    /// Creates an instance from a JSON config for a task box.
    pub create: Option<
        extern "C" fn(
            config: *const u8,
            len: usize,
            init: *const RawTeacherInit,
            handle: *mut *mut c_void,
            err: *mut RawString,
        ) -> i32,
    >,
    /// Writes the next task, exactly `dim` values, into `task`.
    pub propose: Option<
        extern "C" fn(handle: *mut c_void, task: *mut f32, dim: usize, err: *mut RawString) -> i32,
    >,
    /// Learns from the outcome of an episode run on `task` (`dim` values).
    pub observe: Option<
        extern "C" fn(
            handle: *mut c_void,
            task: *const f32,
            dim: usize,
            outcome: *const RawOutcome,
            err: *mut RawString,
        ) -> i32,
    >,
    /// The env refused `task` at reset (no episode ran). Null: ignored.
    pub task_rejected: Option<
        extern "C" fn(
            handle: *mut c_void,
            task: *const f32,
            dim: usize,
            err: *mut RawString,
        ) -> i32,
    >,
    /// Writes the complete state (RNG included) into `out`, allocated by the plugin.
    pub save:
        Option<extern "C" fn(handle: *mut c_void, out: *mut RawString, err: *mut RawString) -> i32>,
    /// Restores a state written by `save`.
    pub load: Option<
        extern "C" fn(
            handle: *mut c_void,
            bytes: *const u8,
            len: usize,
            err: *mut RawString,
        ) -> i32,
    >,
    /// Destroys an instance.
    pub destroy: Option<extern "C" fn(handle: *mut c_void)>,
    /// Frees a string or buffer this library allocated.
    pub free_string: Option<extern "C" fn(s: RawString)>,
}

// SAFETY: the vtable holds only static strings and function pointers.
unsafe impl Send for TeacherVTable {}
// SAFETY: as above.
unsafe impl Sync for TeacherVTable {}

/// The safe Rust side a plugin author implements for one native teacher.
///
/// Determinism: draw every random number from an RNG seeded with [`NativeTeacherInit::seed`]
/// and include it in [`NativeTeacher::save`], so a resumed run proposes what an uninterrupted
/// one would.
pub trait NativeTeacher: Sized + Send + 'static {
    /// Registered name.
    const NAME: &'static CStr;
    /// One-line description.
    const DESCRIPTION: &'static CStr;
    /// The config, deserialised from the manifest's table (`type` and `target` removed).
    type Config: Serialize + for<'de> Deserialize<'de> + Default;
    /// Creates a teacher for `init.task_box`.
    fn create(config: Self::Config, init: &NativeTeacherInit) -> Result<Self, String>;
    /// The next task: a point of the box (`task_box.dim()` values).
    fn propose(&mut self) -> Result<Vec<f32>, String>;
    /// Learns from the outcome of an episode run on `task`.
    fn observe(&mut self, task: &[f32], outcome: &EpisodeOutcome) -> Result<(), String>;
    /// The env refused `task` at reset. Default: nothing.
    fn task_rejected(&mut self, task: &[f32]) -> Result<(), String> {
        let _ = task;
        Ok(())
    }
    /// The complete state as bytes (RNG included).
    fn save(&self) -> Result<Vec<u8>, String>;
    /// Restores a state written by [`NativeTeacher::save`].
    fn load(&mut self, bytes: &[u8]) -> Result<(), String>;
}

/// Reads a [`RawTeacherInit`] (plugin side).
///
/// # Safety
/// The pointers of `raw` must be valid for the lengths it declares.
unsafe fn read_init(raw: &RawTeacherInit) -> Result<NativeTeacherInit, String> {
    // SAFETY: forwarded contract.
    let low = unsafe { ffi::slice(raw.low, raw.dim, "init.low") }?.to_vec();
    // SAFETY: forwarded contract.
    let high = unsafe { ffi::slice(raw.high, raw.dim, "init.high") }?.to_vec();
    let task_box = BoxSpace::new(low, high).map_err(|e| e.to_string())?;
    let feasible = if raw.feasible.is_null() {
        None
    } else {
        // SAFETY: forwarded contract.
        Some(unsafe { ffi::slice(raw.feasible, raw.dim, "init.feasible") }?.to_vec())
    };
    // SAFETY: forwarded contract.
    let spec = unsafe { ffi::slice(raw.env_spec, raw.env_spec_len, "init.env_spec") }?;
    Ok(NativeTeacherInit {
        task_box,
        target: NativeTarget::try_from(raw.target)?.into(),
        seed: raw.seed,
        feasible,
        env: serde_json::from_slice(spec).map_err(|e| format!("init.env_spec: {e}"))?,
    })
}

/// Reads a [`RawOutcome`] (plugin side).
///
/// # Safety
/// The pointers of `raw` must be valid for the lengths it declares.
unsafe fn read_outcome(raw: &RawOutcome) -> Result<EpisodeOutcome, String> {
    let success = match raw.success {
        0 => false,
        1 => true,
        v => return Err(format!("outcome.success is {v} (expected 0 or 1)")),
    };
    Ok(EpisodeOutcome {
        episode_return: raw.episode_return,
        fractional_success: raw.fractional_success,
        success,
        length: raw.length as usize,
        // SAFETY: forwarded contract.
        final_obs: unsafe { ffi::slice(raw.final_obs, raw.final_obs_len, "outcome.final_obs") }?
            .to_vec(),
        // SAFETY: forwarded contract.
        achieved_goal: unsafe {
            ffi::slice(
                raw.achieved_goal,
                raw.achieved_goal_len,
                "outcome.achieved_goal",
            )
        }?
        .to_vec(),
    })
}

mod exports {
    use super::*;

    pub extern "C" fn default_config<T: NativeTeacher>(out: *mut RawString) -> i32 {
        ffi::default_config::<T::Config>(out)
    }

    pub extern "C" fn check_config<T: NativeTeacher>(
        config: *const u8,
        len: usize,
        err: *mut RawString,
    ) -> i32 {
        ffi::status("check_config", err, || {
            // SAFETY: the host passes a valid byte buffer.
            unsafe { ffi::config::<T::Config>(config, len) }.map(|_| ())
        })
    }

    pub extern "C" fn create<T: NativeTeacher>(
        config: *const u8,
        len: usize,
        init: *const RawTeacherInit,
        handle: *mut *mut c_void,
        err: *mut RawString,
    ) -> i32 {
        ffi::status("create", err, || {
            // SAFETY: the host passes a valid byte buffer.
            let cfg: T::Config = unsafe { ffi::config(config, len) }?;
            if init.is_null() {
                return Err("create: null init".into());
            }
            // SAFETY: checked non-null; the host's pointers are valid for the call.
            let init = unsafe { read_init(&*init) }?;
            ffi::store(handle, T::create(cfg, &init)?)
        })
    }

    pub extern "C" fn propose<T: NativeTeacher>(
        handle: *mut c_void,
        task: *mut f32,
        dim: usize,
        err: *mut RawString,
    ) -> i32 {
        ffi::status("propose", err, || {
            // SAFETY: handle came from `create::<T>`.
            let t = unsafe { ffi::instance::<T>(handle) }?;
            // SAFETY: the host passes `dim` writable values.
            let out = unsafe { ffi::slice_mut(task, dim, "propose") }?;
            let x = t.propose()?;
            if x.len() != dim {
                return Err(format!(
                    "propose returned {} values for a task box of dimension {dim}",
                    x.len()
                ));
            }
            out.copy_from_slice(&x);
            Ok(())
        })
    }

    pub extern "C" fn observe<T: NativeTeacher>(
        handle: *mut c_void,
        task: *const f32,
        dim: usize,
        outcome: *const RawOutcome,
        err: *mut RawString,
    ) -> i32 {
        ffi::status("observe", err, || {
            // SAFETY: handle came from `create::<T>`.
            let t = unsafe { ffi::instance::<T>(handle) }?;
            // SAFETY: the host passes `dim` values.
            let task = unsafe { ffi::slice(task, dim, "observe.task") }?;
            if outcome.is_null() {
                return Err("observe: null outcome".into());
            }
            // SAFETY: checked non-null; the host's pointers are valid for the call.
            let outcome = unsafe { read_outcome(&*outcome) }?;
            t.observe(task, &outcome)
        })
    }

    pub extern "C" fn task_rejected<T: NativeTeacher>(
        handle: *mut c_void,
        task: *const f32,
        dim: usize,
        err: *mut RawString,
    ) -> i32 {
        ffi::status("task_rejected", err, || {
            // SAFETY: handle came from `create::<T>`.
            let t = unsafe { ffi::instance::<T>(handle) }?;
            // SAFETY: the host passes `dim` values.
            let task = unsafe { ffi::slice(task, dim, "task_rejected.task") }?;
            t.task_rejected(task)
        })
    }

    pub extern "C" fn save<T: NativeTeacher>(
        handle: *mut c_void,
        out: *mut RawString,
        err: *mut RawString,
    ) -> i32 {
        ffi::status("save", err, || {
            // SAFETY: handle came from `create::<T>`.
            let t = unsafe { ffi::instance::<T>(handle) }?;
            let bytes = t.save()?;
            // SAFETY: out-pointer checked by `put`.
            unsafe { ffi::put(out, RawString::from_bytes(bytes), "save") }
        })
    }

    pub extern "C" fn load<T: NativeTeacher>(
        handle: *mut c_void,
        bytes: *const u8,
        len: usize,
        err: *mut RawString,
    ) -> i32 {
        ffi::status("load", err, || {
            // SAFETY: handle came from `create::<T>`.
            let t = unsafe { ffi::instance::<T>(handle) }?;
            // SAFETY: the host passes `len` bytes.
            let bytes = unsafe { ffi::slice(bytes, len, "load") }?;
            t.load(bytes)
        })
    }

    pub extern "C" fn destroy<T: NativeTeacher>(handle: *mut c_void) {
        // SAFETY: handle came from `create::<T>` and is destroyed once.
        unsafe { ffi::destroy::<T>(handle) }
    }
}

impl TeacherVTable {
    /// The vtable of `T`, leaked (plugins are never unloaded).
    pub fn of<T: NativeTeacher>() -> &'static TeacherVTable {
        Box::leak(Box::new(TeacherVTable {
            name: T::NAME.as_ptr(),
            description: T::DESCRIPTION.as_ptr(),
            default_config: Some(exports::default_config::<T>),
            check_config: Some(exports::check_config::<T>),
            create: Some(exports::create::<T>),
            propose: Some(exports::propose::<T>),
            observe: Some(exports::observe::<T>),
            task_rejected: Some(exports::task_rejected::<T>),
            save: Some(exports::save::<T>),
            load: Some(exports::load::<T>),
            destroy: Some(exports::destroy::<T>),
            free_string: Some(ffi::free_string),
        }))
    }
}
