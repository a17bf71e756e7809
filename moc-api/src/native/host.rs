//! Host side of the native plugin ABI: loading, version check, and the adapter that turns a
//! native module declaration into a [`CurriculumModule`].

use std::ffi::{CStr, c_void};
use std::path::Path;
use std::sync::{Arc, Mutex};

use serde::{Deserialize, Serialize};

use super::{
    ABI_VERSION, ENTRY_SYMBOL, HostApi, ModuleVTable, NativeEffect, NativeShape, NativeSquash,
    RawString, VERSION_SYMBOL,
};
use crate::backend::Tensor;
use crate::curriculum::{
    BaseInput, BaseRnnShape, CurriculumModule, CurriculumModuleConfig, ModuleEffect,
};
use crate::env::EnvSpec;
use crate::error::{MocError, Result};
use crate::registry::{NATIVE, NativeEntry, PluginInfo, PluginKind, PluginSource};

/// A registered native module factory: its vtable and the library that owns it.
#[derive(Clone)]
pub struct NativeModuleFactory {
    vtable: &'static ModuleVTable,
    library: Arc<libloading::Library>,
    path: String,
}

static LIBRARIES: Mutex<Vec<Arc<libloading::Library>>> = Mutex::new(Vec::new());

struct Pending {
    vtables: Vec<&'static ModuleVTable>,
}

extern "C" fn register_module(context: *mut c_void, vtable: *const ModuleVTable) -> i32 {
    if context.is_null() || vtable.is_null() {
        return 1;
    }
    // SAFETY: context is the `Pending` the loader passed; the vtable is 'static by contract.
    let pending = unsafe { &mut *(context as *mut Pending) };
    pending.vtables.push(unsafe { &*vtable });
    0
}

fn take_string(vt: &ModuleVTable, s: RawString) -> String {
    // SAFETY: the string was written by the plugin and is freed by it right after.
    let out = unsafe { s.to_string_lossy() };
    (vt.free_string)(s);
    out
}

/// Loads a native plugin and registers its factories; returns what it registered.
///
/// Every failure is one line naming the path and the cause: a missing file, a library that
/// cannot be opened, a missing entry symbol, a wrong ABI version, an entry or factory that
/// fails or panics. The library is never unloaded.
pub fn load_plugin(path: &Path) -> Result<Vec<PluginInfo>> {
    let shown = path.display().to_string();
    let fail = |cause: String| MocError::plugin(format!("plugin {shown}: {cause}"));
    if !path.exists() {
        return Err(fail("no such file".into()));
    }
    // SAFETY: loading a library runs its initialisers; that is the point of a plugin.
    let library = unsafe { libloading::Library::new(path) }
        .map_err(|e| fail(format!("cannot open library: {e}")))?;
    let version = {
        // SAFETY: the symbol's type is fixed by the ABI.
        let f: libloading::Symbol<extern "C" fn() -> u32> =
            unsafe { library.get(VERSION_SYMBOL.as_bytes()) }.map_err(|_| {
                fail(format!(
                    "not a moc plugin: no `{VERSION_SYMBOL}` symbol (build it with moc_api::export_plugin!)"
                ))
            })?;
        f()
    };
    if version != ABI_VERSION {
        return Err(fail(format!(
            "ABI version {version}, but this host speaks version {ABI_VERSION}; rebuild the plugin against this moc-api"
        )));
    }
    let mut pending = Pending { vtables: vec![] };
    {
        // SAFETY: the symbol's type is fixed by the ABI.
        let entry: libloading::Symbol<unsafe extern "C" fn(*const HostApi) -> i32> =
            unsafe { library.get(ENTRY_SYMBOL.as_bytes()) }
                .map_err(|_| fail(format!("not a moc plugin: no `{ENTRY_SYMBOL}` symbol")))?;
        let api = HostApi {
            abi_version: ABI_VERSION,
            context: &mut pending as *mut Pending as *mut c_void,
            register_curriculum_module: register_module,
        };
        // SAFETY: api outlives the call; the plugin catches its own panics.
        let code = unsafe { entry(&api) };
        if code != 0 {
            return Err(fail(format!("`{ENTRY_SYMBOL}` failed with code {code}")));
        }
    }
    let library = Arc::new(library);
    let mut infos = Vec::new();
    for vt in pending.vtables {
        // SAFETY: static NUL-terminated strings by contract.
        let name = unsafe { CStr::from_ptr(vt.name) }
            .to_string_lossy()
            .into_owned();
        let description = unsafe { CStr::from_ptr(vt.description) }
            .to_string_lossy()
            .into_owned();
        let mut out = RawString::empty();
        let code = (vt.default_config)(&mut out);
        let text = take_string(vt, out);
        if code != 0 {
            return Err(fail(format!("factory `{name}`: {text}")));
        }
        let mut config: serde_json::Value = serde_json::from_str(&text)
            .map_err(|e| fail(format!("factory `{name}`: default config is not JSON: {e}")))?;
        if let serde_json::Value::Object(m) = &mut config {
            let mut tagged = serde_json::Map::new();
            tagged.insert("type".into(), name.clone().into());
            tagged.extend(std::mem::take(m));
            *m = tagged;
        }
        let info = PluginInfo {
            kind: PluginKind::CurriculumModule,
            name: name.clone(),
            description,
            config,
            source: PluginSource::Native(shown.clone()),
        };
        if crate::registry::names(PluginKind::CurriculumModule).contains(&name) {
            return Err(fail(format!(
                "curriculum-module `{name}` is already registered"
            )));
        }
        NATIVE
            .write()
            .expect("native registry lock")
            .push(NativeEntry {
                info: info.clone(),
                module: Some(NativeModuleFactory {
                    vtable: vt,
                    library: library.clone(),
                    path: shown.clone(),
                }),
            });
        infos.push(info);
    }
    LIBRARIES.lock().expect("library list lock").push(library);
    Ok(infos)
}

/// A native module's config as it appears in a manifest: the plugin's name and its fields.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct NativeModuleConfig {
    /// Registered name of the native module.
    pub name: String,
    /// Its config fields (without `type`).
    pub config: serde_json::Value,
}

/// Builds a native module config from a manifest table whose `type` names a native module.
pub fn native_module_config(spec: &serde_json::Value) -> Result<Box<dyn CurriculumModuleConfig>> {
    let name = crate::registry::type_name(spec)?.to_string();
    let mut fields = spec.clone();
    if let serde_json::Value::Object(m) = &mut fields {
        m.remove("type");
    }
    let cfg = NativeModuleConfig {
        name,
        config: fields,
    };
    // Validate now so that a bad field fails at manifest load, not mid-run.
    cfg.build()?;
    Ok(Box::new(cfg))
}

fn factory(name: &str) -> Result<NativeModuleFactory> {
    NATIVE
        .read()
        .expect("native registry lock")
        .iter()
        .find(|e| e.info.name == name)
        .and_then(|e| e.module.clone())
        .ok_or_else(|| MocError::Unknown {
            kind: PluginKind::CurriculumModule.to_string(),
            name: name.to_string(),
            available: crate::registry::names(PluginKind::CurriculumModule),
        })
}

#[typetag::serde(name = "native")]
impl CurriculumModuleConfig for NativeModuleConfig {
    fn build(&self) -> Result<Box<dyn CurriculumModule>> {
        let f = factory(&self.name)?;
        let vt = f.vtable;
        let bytes = serde_json::to_vec(&self.config).expect("JSON value serialises");
        let mut handle: *mut c_void = std::ptr::null_mut();
        let mut err = RawString::empty();
        let code = (vt.create)(bytes.as_ptr(), bytes.len(), &mut handle, &mut err);
        let msg = take_string(vt, err);
        if code != 0 {
            return Err(MocError::plugin(format!(
                "plugin {}: curriculum-module `{}`: {msg}",
                f.path, self.name
            )));
        }
        let mut out = RawString::empty();
        let code = (vt.role)(handle, &mut out);
        let role = take_string(vt, out);
        if code != 0 {
            (vt.destroy)(handle);
            return Err(MocError::plugin(format!("plugin {}: role: {role}", f.path)));
        }
        Ok(Box::new(NativeModuleInstance {
            factory: f,
            handle,
            role,
        }))
    }
}

struct NativeModuleInstance {
    factory: NativeModuleFactory,
    handle: *mut c_void,
    role: String,
}

// SAFETY: the handle is only used through the vtable from one thread at a time (&mut / owned).
unsafe impl Send for NativeModuleInstance {}

impl Drop for NativeModuleInstance {
    fn drop(&mut self) {
        (self.factory.vtable.destroy)(self.handle);
        let _ = &self.factory.library; // keeps the library alive until here
    }
}

impl NativeModuleInstance {
    fn declared(&self, env: &EnvSpec) -> Result<NativeShape> {
        let vt = self.factory.vtable;
        let bytes = serde_json::to_vec(env).expect("EnvSpec serialises");
        let mut shape = NativeShape {
            hidden: 0,
            output: 0,
            effect: NativeEffect::Context,
            squash: NativeSquash::Identity,
            mu: 0.0,
        };
        let mut err = RawString::empty();
        let code = (vt.shape)(
            self.handle,
            bytes.as_ptr(),
            bytes.len(),
            &mut shape,
            &mut err,
        );
        let msg = take_string(vt, err);
        if code != 0 {
            return Err(MocError::plugin(format!(
                "plugin {}: shape of `{}`: {msg}",
                self.factory.path, self.role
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
        let s = self.declared(env)?;
        Ok(BaseRnnShape {
            input: env.observation.dim(),
            hidden: s.hidden,
            output: s.output,
        })
    }

    fn input(&self) -> BaseInput {
        BaseInput::LastFinalObservation
    }

    fn effect(&self, env: &EnvSpec, y: Tensor<2>) -> Result<ModuleEffect> {
        let s = self.declared(env)?;
        let y = squash(y, s.squash);
        let row = |y: Tensor<2>| y.slice(0..1).squeeze_dim::<1>(0);
        Ok(match s.effect {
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
                phi: {
                    let b = y.dims()[0];
                    y.slice([0..b, 0..1]).squeeze_dim::<1>(1)
                },
                mu: s.mu,
            },
        })
    }
}
