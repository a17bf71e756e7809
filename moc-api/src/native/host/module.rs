//! A native curriculum module as a [`CurriculumModule`]: the plugin declares, the host computes
//! the effect from the Base-RNN output with its own autodiff.

use std::ffi::c_void;

use serde::{Deserialize, Serialize};

use super::{Origin, VTableHead, call_status, default_config, required, take_string};
use crate::backend::Tensor;
use crate::curriculum::{
    BaseInput, BaseRnnShape, CurriculumModule, CurriculumModuleConfig, ModuleEffect,
};
use crate::env::EnvSpec;
use crate::error::{MocError, Result};
use crate::native::{
    ModuleDeclaration, ModuleVTable, NativeEffect, NativeShape, NativeSquash, RawModuleDeclaration,
    RawString,
};
use crate::registry::{PluginInfo, PluginKind};

type Create = extern "C" fn(*const u8, usize, *mut *mut c_void, *mut RawString) -> i32;
type Describe =
    extern "C" fn(*mut c_void, *mut RawString, *mut RawModuleDeclaration, *mut RawString) -> i32;
type Shape = extern "C" fn(*mut c_void, *const u8, usize, *mut NativeShape, *mut RawString) -> i32;

/// A checked module vtable: every function pointer present.
#[derive(Clone)]
pub struct ModuleFactory {
    origin: Origin,
    create: Create,
    describe: Describe,
    shape: Shape,
    destroy: extern "C" fn(*mut c_void),
    free_string: extern "C" fn(RawString),
}

impl ModuleFactory {
    /// Checks a registered vtable (names, null pointers, default config).
    pub(crate) fn check(
        vt: &ModuleVTable,
        path: &str,
    ) -> std::result::Result<(PluginInfo, Self), String> {
        let head = VTableHead::check(
            PluginKind::CurriculumModule,
            vt.name,
            vt.description,
            vt.free_string,
            path,
        )?;
        let at = |e: String| head.at(e);
        let free_string = head.free_string;
        let f = Self {
            origin: head.origin.clone(),
            create: required(vt.create, "create").map_err(at)?,
            describe: required(vt.describe, "describe").map_err(at)?,
            shape: required(vt.shape, "shape").map_err(at)?,
            destroy: required(vt.destroy, "destroy").map_err(at)?,
            free_string,
        };
        let default = required(vt.default_config, "default_config").map_err(at)?;
        let config = default_config(default, free_string, &head.origin.name, Default::default())
            .map_err(at)?;
        Ok((head.info(config), f))
    }

    /// Creates an instance and reads its role and declaration.
    pub(crate) fn create(&self, config: &serde_json::Value) -> Result<NativeModuleInstance> {
        let bytes = serde_json::to_vec(config).expect("JSON value serialises");
        let mut handle: *mut c_void = std::ptr::null_mut();
        let mut err = RawString::empty();
        let code = (self.create)(bytes.as_ptr(), bytes.len(), &mut handle, &mut err);
        call_status(code, self.free_string, err).map_err(|e| self.origin.error(e))?;
        if handle.is_null() {
            return Err(self.origin.error("create returned a null handle"));
        }
        // From here the instance owns the handle (destroyed on drop, also on the errors below).
        let mut instance = NativeModuleInstance {
            factory: self.clone(),
            handle,
            role: String::new(),
            sizes: std::cell::RefCell::new(None),
            declaration: ModuleDeclaration {
                effect: NativeEffect::Context,
                squash: NativeSquash::Identity,
                mu: 0.0,
            },
        };
        let mut role = RawString::empty();
        let mut raw = RawModuleDeclaration {
            effect: u32::MAX,
            squash: u32::MAX,
            mu: 0.0,
        };
        let mut err = RawString::empty();
        let code = (self.describe)(handle, &mut role, &mut raw, &mut err);
        let role = take_string(self.free_string, role);
        call_status(code, self.free_string, err)
            .map_err(|e| self.origin.error(format!("describe: {e}")))?;
        if role.is_empty() {
            return Err(self.origin.error("describe: empty role name"));
        }
        instance.role = role;
        instance.declaration = ModuleDeclaration::try_from(raw)
            .map_err(|e| self.origin.error(format!("describe: {e}")))?;
        Ok(instance)
    }
}

/// A native module's config as it appears after [`crate::registry::typed_config`]: the
/// plugin's name and its fields.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct NativeModuleConfig {
    /// Registered name of the native module.
    pub name: String,
    /// Its config fields (without `type`).
    pub config: serde_json::Value,
}

/// Builds a native module config from a manifest table whose `type` names a native module
/// (the same as [`crate::registry::typed_config`] for kind `curriculum-module`).
pub fn native_module_config(spec: &serde_json::Value) -> Result<Box<dyn CurriculumModuleConfig>> {
    crate::registry::typed_config::<dyn CurriculumModuleConfig>(PluginKind::CurriculumModule, spec)
}

#[typetag::serde(name = "native")]
impl CurriculumModuleConfig for NativeModuleConfig {
    fn build(&self) -> Result<Box<dyn CurriculumModule>> {
        match super::factory(PluginKind::CurriculumModule, &self.name)? {
            super::NativeFactory::Module(f) => Ok(Box::new(f.create(&self.config)?)),
            _ => unreachable!("factory() filters by kind"),
        }
    }
}

/// A live native module.
pub(crate) struct NativeModuleInstance {
    factory: ModuleFactory,
    handle: *mut c_void,
    role: String,
    declaration: ModuleDeclaration,
    /// The last env's declared sizes (asked once per env, not at every effect).
    sizes: std::cell::RefCell<Option<(EnvSpec, NativeShape)>>,
}

// SAFETY: the ABI lets a handle move between threads (Rust plugins' `NativeModule: Send`);
// the host uses it from one thread at a time (`&mut self` or owned).
unsafe impl Send for NativeModuleInstance {}

impl Drop for NativeModuleInstance {
    fn drop(&mut self) {
        (self.factory.destroy)(self.handle);
    }
}

impl NativeModuleInstance {
    fn sizes(&self, env: &EnvSpec) -> Result<NativeShape> {
        if let Some((known, shape)) = &*self.sizes.borrow()
            && known == env
        {
            return Ok(*shape);
        }
        let shape = self.ask_sizes(env)?;
        *self.sizes.borrow_mut() = Some((env.clone(), shape));
        Ok(shape)
    }

    fn ask_sizes(&self, env: &EnvSpec) -> Result<NativeShape> {
        let origin = &self.factory.origin;
        let bytes = serde_json::to_vec(env).expect("EnvSpec serialises");
        let mut shape = NativeShape {
            hidden: 0,
            output: 0,
        };
        let mut err = RawString::empty();
        let code = (self.factory.shape)(
            self.handle,
            bytes.as_ptr(),
            bytes.len(),
            &mut shape,
            &mut err,
        );
        call_status(code, self.factory.free_string, err)
            .map_err(|e| origin.error(format!("shape: {e}")))?;
        if shape.hidden == 0 || shape.output == 0 {
            return Err(origin.error(format!(
                "shape: hidden {} and output {} must be positive",
                shape.hidden, shape.output
            )));
        }
        let needed = match self.declaration.effect {
            NativeEffect::Goal => Some(crate::teacher::TaskTarget::Goal.space(env)?.dim()),
            NativeEffect::InitialState => {
                Some(crate::teacher::TaskTarget::InitialState.space(env)?.dim())
            }
            NativeEffect::Potential => Some(1),
            NativeEffect::Context => None,
        };
        if let Some(n) = needed
            && shape.output != n
        {
            return Err(origin.error(format!(
                "shape: a {:?} module needs output {n} for env `{}`, declared {}",
                self.declaration.effect, env.name, shape.output
            )));
        }
        Ok(shape)
    }
}

fn squash(y: Tensor<2>, s: NativeSquash) -> Tensor<2> {
    match s {
        NativeSquash::Identity => y,
        NativeSquash::Tanh => y.tanh(),
        NativeSquash::Sigmoid => burn::tensor::activation::sigmoid(y),
    }
}

impl CurriculumModule for NativeModuleInstance {
    fn role(&self) -> &str {
        &self.role
    }

    fn shape(&self, env: &EnvSpec) -> Result<BaseRnnShape> {
        let s = self.sizes(env)?;
        Ok(BaseRnnShape {
            input: env.observation.dim(),
            hidden: s.hidden,
            output: s.output,
        })
    }

    /// A potential `Phi(s)` reads the state at every step; every other effect reads the last
    /// episode's final observation once per outer episode.
    fn input(&self) -> BaseInput {
        match self.declaration.effect {
            NativeEffect::Potential => BaseInput::State,
            _ => BaseInput::LastFinalObservation,
        }
    }

    fn effect(&self, env: &EnvSpec, y: Tensor<2>) -> Result<ModuleEffect> {
        let d = self.declaration;
        let [rows, cols] = y.dims();
        let expected = self.sizes(env)?.output;
        if cols != expected || rows == 0 {
            return Err(MocError::invalid(format!(
                "native module `{}`: Base-RNN output is [{rows}, {cols}], expected [B >= 1, {expected}]",
                self.role
            )));
        }
        let y = squash(y, d.squash);
        let row = |y: Tensor<2>| y.slice(0..1).squeeze_dim::<1>(0);
        Ok(match d.effect {
            NativeEffect::Context => ModuleEffect::Context(row(y)),
            NativeEffect::Goal => {
                let space = crate::teacher::TaskTarget::Goal.space(env)?;
                ModuleEffect::Goal(crate::backend::unit_to_box(row(y).clamp(-1.0, 1.0), space))
            }
            NativeEffect::InitialState => {
                let space = crate::teacher::TaskTarget::InitialState.space(env)?;
                ModuleEffect::InitialState(crate::backend::unit_to_box(
                    row(y).clamp(-1.0, 1.0),
                    space,
                ))
            }
            NativeEffect::Potential => ModuleEffect::Potential {
                phi: y.slice([0..rows, 0..1]).squeeze_dim::<1>(1),
                mu: d.mu,
            },
        })
    }
}
