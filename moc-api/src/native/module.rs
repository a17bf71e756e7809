//! Native curriculum modules: a declaration the host turns into a [`crate::CurriculumModule`].
//!
//! A module declares, independently of the env, its role, what its Base-RNN output drives
//! ([`NativeEffect`]), the squashing and `mu`; for a given env it declares the Base-RNN's hidden
//! and output sizes ([`NativeShape`]). A potential reads the state at every step
//! (`BaseInput::State`); every other effect reads the last episode's final observation.

use std::ffi::{CStr, c_char, c_void};

use serde::{Deserialize, Serialize};

use super::RawString;
use super::ffi;
use crate::env::EnvSpec;

/// What a native module's output drives (crosses the ABI as `u32`).
#[repr(u32)]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum NativeEffect {
    /// An initial state (output size = initial-state dim, squashed into the box).
    InitialState = 0,
    /// A goal (output size = goal dim, squashed into the box).
    Goal = 1,
    /// A context vector for the agent and critic.
    Context = 2,
    /// A potential `Phi(s)` (output size 1, evaluated per state).
    Potential = 3,
}

impl TryFrom<u32> for NativeEffect {
    type Error = String;
    fn try_from(v: u32) -> Result<Self, String> {
        Ok(match v {
            0 => Self::InitialState,
            1 => Self::Goal,
            2 => Self::Context,
            3 => Self::Potential,
            _ => {
                return Err(format!(
                    "effect {v} is not one of 0 (initial-state), 1 (goal), 2 (context), 3 (potential)"
                ));
            }
        })
    }
}

/// The squashing applied to the Base-RNN output before its effect (crosses as `u32`).
#[repr(u32)]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum NativeSquash {
    /// `y`.
    Identity = 0,
    /// `tanh(y)`.
    Tanh = 1,
    /// `sigmoid(y)`.
    Sigmoid = 2,
}

impl TryFrom<u32> for NativeSquash {
    type Error = String;
    fn try_from(v: u32) -> Result<Self, String> {
        Ok(match v {
            0 => Self::Identity,
            1 => Self::Tanh,
            2 => Self::Sigmoid,
            _ => {
                return Err(format!(
                    "squash {v} is not one of 0 (identity), 1 (tanh), 2 (sigmoid)"
                ));
            }
        })
    }
}

/// A module's env-independent declaration, typed (the Rust side of [`RawModuleDeclaration`]).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ModuleDeclaration {
    /// What the output drives.
    pub effect: NativeEffect,
    /// Squashing of the output.
    pub squash: NativeSquash,
    /// `mu` of the shaping term (potential modules only).
    pub mu: f32,
}

/// [`ModuleDeclaration`] as it crosses the ABI.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RawModuleDeclaration {
    /// A [`NativeEffect`] value.
    pub effect: u32,
    /// A [`NativeSquash`] value.
    pub squash: u32,
    /// `mu` of the shaping term.
    pub mu: f32,
}

impl TryFrom<RawModuleDeclaration> for ModuleDeclaration {
    type Error = String;
    fn try_from(raw: RawModuleDeclaration) -> Result<Self, String> {
        if !raw.mu.is_finite() {
            return Err(format!("mu is {} (must be finite)", raw.mu));
        }
        Ok(Self {
            effect: raw.effect.try_into()?,
            squash: raw.squash.try_into()?,
            mu: raw.mu,
        })
    }
}

impl From<ModuleDeclaration> for RawModuleDeclaration {
    fn from(d: ModuleDeclaration) -> Self {
        Self {
            effect: d.effect as u32,
            squash: d.squash as u32,
            mu: d.mu,
        }
    }
}

/// A module's Base-RNN sizes for one env, returned by [`ModuleVTable::shape`].
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct NativeShape {
    /// Base-RNN hidden size.
    pub hidden: usize,
    /// Base-RNN output size.
    pub output: usize,
}

/// The C vtable of a native curriculum-module factory. Every function pointer is required.
#[repr(C)]
pub struct ModuleVTable {
    /// Registered name (NUL-terminated, static).
    pub name: *const c_char,
    /// One-line description (NUL-terminated, static).
    pub description: *const c_char,
    /// Writes the default config as a JSON object into `out`; on failure `out` holds the error.
    pub default_config: Option<extern "C" fn(out: *mut RawString) -> i32>,
    /// Creates an instance from a JSON config (handle in `handle`).
    pub create: Option<
        extern "C" fn(
            config: *const u8,
            len: usize,
            handle: *mut *mut c_void,
            err: *mut RawString,
        ) -> i32,
    >,
    /// Writes the role name into `role` and the declaration into `out`.
    pub describe: Option<
        extern "C" fn(
            handle: *mut c_void,
            role: *mut RawString,
            out: *mut RawModuleDeclaration,
            err: *mut RawString,
        ) -> i32,
    >,
    /// Declares the Base-RNN sizes for an env spec given as JSON.
    pub shape: Option<
        extern "C" fn(
            handle: *mut c_void,
            env_spec: *const u8,
            len: usize,
            out: *mut NativeShape,
            err: *mut RawString,
        ) -> i32,
    >,
    /// Destroys an instance.
    pub destroy: Option<extern "C" fn(handle: *mut c_void)>,
    /// Frees a string this library allocated.
    pub free_string: Option<extern "C" fn(s: RawString)>,
}

// SAFETY: the vtable holds only static strings and function pointers.
unsafe impl Send for ModuleVTable {}
// SAFETY: as above.
unsafe impl Sync for ModuleVTable {}

/// The safe Rust side a plugin author implements for one native curriculum module.
///
/// `Send`: the host moves instances between threads (never using one from two at once).
pub trait NativeModule: Sized + Send + 'static {
    /// Registered name.
    const NAME: &'static CStr;
    /// One-line description.
    const DESCRIPTION: &'static CStr;
    /// The config, deserialised from the manifest's table (`type` removed).
    type Config: Serialize + for<'de> Deserialize<'de> + Default;
    /// Creates an instance.
    fn create(config: Self::Config) -> Result<Self, String>;
    /// Role name (its one-hot slot).
    fn role(&self) -> String;
    /// What the output drives, its squashing and `mu` (independent of the env).
    fn declaration(&self) -> ModuleDeclaration;
    /// Declares the Base-RNN sizes for `env`.
    fn shape(&self, env: &EnvSpec) -> Result<NativeShape, String>;
}

mod exports {
    use super::*;

    pub extern "C" fn default_config<M: NativeModule>(out: *mut RawString) -> i32 {
        ffi::default_config::<M::Config>(out)
    }

    pub extern "C" fn create<M: NativeModule>(
        config: *const u8,
        len: usize,
        handle: *mut *mut c_void,
        err: *mut RawString,
    ) -> i32 {
        ffi::status("create", err, || {
            // SAFETY: the host passes a valid byte buffer.
            let cfg: M::Config = unsafe { ffi::config(config, len) }?;
            ffi::store(handle, M::create(cfg)?)
        })
    }

    pub extern "C" fn describe<M: NativeModule>(
        handle: *mut c_void,
        role: *mut RawString,
        out: *mut RawModuleDeclaration,
        err: *mut RawString,
    ) -> i32 {
        ffi::status("describe", err, || {
            // SAFETY: handle came from `create::<M>`.
            let m = unsafe { ffi::instance::<M>(handle) }?;
            if role.is_null() {
                return Err("describe: null role out-pointer".into());
            }
            // SAFETY: out-pointer checked by `put`.
            unsafe { ffi::put(out, m.declaration().into(), "describe") }?;
            ffi::write_string(role, m.role());
            Ok(())
        })
    }

    pub extern "C" fn shape<M: NativeModule>(
        handle: *mut c_void,
        env_spec: *const u8,
        len: usize,
        out: *mut NativeShape,
        err: *mut RawString,
    ) -> i32 {
        ffi::status("shape", err, || {
            // SAFETY: handle came from `create::<M>`.
            let m = unsafe { ffi::instance::<M>(handle) }?;
            // SAFETY: the host passes a valid byte buffer.
            let bytes = unsafe { ffi::slice(env_spec, len, "env spec") }?;
            let env: EnvSpec = serde_json::from_slice(bytes).map_err(|e| e.to_string())?;
            let s = m.shape(&env)?;
            // SAFETY: out-pointer checked by `put`.
            unsafe { ffi::put(out, s, "shape") }
        })
    }

    pub extern "C" fn destroy<M: NativeModule>(handle: *mut c_void) {
        // SAFETY: handle came from `create::<M>` and is destroyed once.
        unsafe { ffi::destroy::<M>(handle) }
    }
}

impl ModuleVTable {
    /// The vtable of `M`, leaked (plugins are never unloaded).
    pub fn of<M: NativeModule>() -> &'static ModuleVTable {
        Box::leak(Box::new(ModuleVTable {
            name: M::NAME.as_ptr(),
            description: M::DESCRIPTION.as_ptr(),
            default_config: Some(exports::default_config::<M>),
            create: Some(exports::create::<M>),
            describe: Some(exports::describe::<M>),
            shape: Some(exports::shape::<M>),
            destroy: Some(exports::destroy::<M>),
            free_string: Some(ffi::free_string),
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn enums_cross_as_checked_u32() {
        for e in [
            NativeEffect::InitialState,
            NativeEffect::Goal,
            NativeEffect::Context,
            NativeEffect::Potential,
        ] {
            assert_eq!(NativeEffect::try_from(e as u32), Ok(e));
        }
        let err = NativeEffect::try_from(4).unwrap_err();
        assert!(
            err.contains("effect 4") && err.contains("potential"),
            "{err}"
        );
        assert!(NativeSquash::try_from(3).unwrap_err().contains("squash 3"));
        let raw = RawModuleDeclaration {
            effect: 3,
            squash: 1,
            mu: f32::NAN,
        };
        assert!(ModuleDeclaration::try_from(raw).unwrap_err().contains("mu"));
    }
}
