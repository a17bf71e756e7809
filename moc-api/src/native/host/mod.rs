//! Host side of the native plugin ABI: loading (version check first, never unloading), the
//! check of every vtable a library registers, and the adapters that make native factories
//! ordinary plugins: [`module`] (a [`crate::CurriculumModule`] computed by the host), [`teacher`]
//! (a [`crate::Teacher`]) and [`env`] (an [`crate::Environment`]).
//!
//! A manifest names a native plugin by its registered name like any other; [`typed_config`]
//! (crate::registry::typed_config) turns its table into the kind's `native` config, which
//! carries the name and the plugin's own fields as JSON.

use std::ffi::{CStr, c_char, c_void};
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use super::{
    ABI_VERSION, ENTRY_SYMBOL, EnvVTable, HostApi, ModuleVTable, RawString, TeacherVTable,
    VERSION_SYMBOL,
};
use crate::error::{MocError, Result};
use crate::registry::{PluginInfo, PluginKind, PluginSource, RuntimePlugin};

pub mod env;
pub mod module;
pub mod teacher;

pub use env::NativeEnvConfig;
pub use module::{NativeModuleConfig, native_module_config};
pub use teacher::NativeTeacherConfig;

/// A registered native factory of one kind.
#[derive(Clone)]
pub enum NativeFactory {
    /// A curriculum module.
    Module(module::ModuleFactory),
    /// A teacher.
    Teacher(teacher::TeacherFactory),
    /// An environment.
    Env(env::EnvFactory),
}

/// Where a factory came from, for error messages: `plugin PATH: KIND `NAME``.
#[derive(Clone, Debug)]
pub struct Origin {
    /// The library's path as given.
    pub path: String,
    /// The kind.
    pub kind: PluginKind,
    /// The registered name.
    pub name: String,
}

impl Origin {
    /// An error of this factory: `plugin PATH: KIND `NAME`: what`.
    pub fn error(&self, what: impl std::fmt::Display) -> MocError {
        MocError::plugin(format!(
            "plugin {}: {} `{}`: {what}",
            self.path, self.kind, self.name
        ))
    }
}

/// Copies a plugin-allocated string out and frees it through the plugin.
pub(crate) fn take_string(free: extern "C" fn(RawString), s: RawString) -> String {
    // SAFETY: the string was written by the plugin (or is empty) and is freed by it right after.
    let out = unsafe { s.to_string_lossy() };
    free(s);
    out
}

/// Copies a plugin-allocated buffer out and frees it through the plugin.
pub(crate) fn take_bytes(free: extern "C" fn(RawString), s: RawString) -> Vec<u8> {
    // SAFETY: as in `take_string`.
    let out = unsafe { s.to_bytes() };
    free(s);
    out
}

/// Every library this process opened, by canonical path, with what its load gave. A library is
/// never unloaded (also when its load failed after its code ran), and loading one path twice
/// (e.g. through `--plugin` and a manifest's `plugins`) returns the first load's result.
static LOADED: Mutex<Vec<(PathBuf, Result<Vec<PluginInfo>>)>> = Mutex::new(Vec::new());

/// Vtables a library's entry function handed to the host, checked after the entry returns.
#[derive(Default)]
struct Pending {
    modules: Vec<*const ModuleVTable>,
    teachers: Vec<*const TeacherVTable>,
    envs: Vec<*const EnvVTable>,
}

// The callbacks run inside the plugin's entry call: they only record (no panic can unwind
// into the plugin's frames).
extern "C" fn register_module(context: *mut c_void, vtable: *const ModuleVTable) -> i32 {
    record(context, |p| p.modules.push(vtable), vtable.is_null())
}
extern "C" fn register_teacher(context: *mut c_void, vtable: *const TeacherVTable) -> i32 {
    record(context, |p| p.teachers.push(vtable), vtable.is_null())
}
extern "C" fn register_env(context: *mut c_void, vtable: *const EnvVTable) -> i32 {
    record(context, |p| p.envs.push(vtable), vtable.is_null())
}

fn record(context: *mut c_void, push: impl FnOnce(&mut Pending), null: bool) -> i32 {
    if context.is_null() || null {
        return 1;
    }
    // SAFETY: context is the `Pending` the loader passed, alive for the entry call.
    push(unsafe { &mut *(context as *mut Pending) });
    0
}

/// The fields every kind's vtable starts with, checked: name, description and `free_string`.
pub(crate) struct VTableHead {
    /// Where the factory comes from (path, kind, name).
    pub origin: Origin,
    /// The plugin's one-line description.
    pub description: String,
    /// The library's string deallocator.
    pub free_string: extern "C" fn(RawString),
}

impl VTableHead {
    /// Reads and checks the shared fields of a `kind` vtable from the library at `path`.
    pub(crate) fn check(
        kind: PluginKind,
        name: *const c_char,
        description: *const c_char,
        free_string: Option<extern "C" fn(RawString)>,
        path: &str,
    ) -> std::result::Result<Self, String> {
        let name = static_str(name, &format!("{kind} name"))?;
        let at = |e: String| format!("{kind} `{name}`: {e}");
        let description = static_str(description, "description").map_err(at)?;
        let free_string = required(free_string, "free_string").map_err(at)?;
        Ok(Self {
            origin: Origin {
                path: path.into(),
                kind,
                name,
            },
            description,
            free_string,
        })
    }

    /// An error of this vtable: `KIND `NAME`: e`.
    pub(crate) fn at(&self, e: String) -> String {
        format!("{} `{}`: {e}", self.origin.kind, self.origin.name)
    }

    /// The registry's entry of this factory, with its default config.
    pub(crate) fn info(self, config: serde_json::Value) -> PluginInfo {
        PluginInfo {
            kind: self.origin.kind,
            source: PluginSource::Native(self.origin.path),
            name: self.origin.name,
            description: self.description,
            config,
            test_only: false,
        }
    }
}

/// A NUL-terminated static string of a vtable; an error when null or not UTF-8.
pub(crate) fn static_str(ptr: *const c_char, what: &str) -> std::result::Result<String, String> {
    if ptr.is_null() {
        return Err(format!("{what} is a null pointer"));
    }
    // SAFETY: non-null and NUL-terminated by contract (the vtable's strings are static).
    unsafe { CStr::from_ptr(ptr) }
        .to_str()
        .map(str::to_string)
        .map_err(|_| format!("{what} is not UTF-8"))
}

/// A required function pointer of a vtable; an error naming the field when null.
pub(crate) fn required<F: Copy>(f: Option<F>, field: &str) -> std::result::Result<F, String> {
    f.ok_or_else(|| format!("vtable field `{field}` is a null pointer"))
}

/// A factory's default config: the plugin's JSON object, tagged with `type` first (and with
/// the host's fields, e.g. a teacher's `target`).
pub(crate) fn default_config(
    default_config: extern "C" fn(*mut RawString) -> i32,
    free: extern "C" fn(RawString),
    name: &str,
    host_fields: serde_json::Map<String, serde_json::Value>,
) -> std::result::Result<serde_json::Value, String> {
    let mut out = RawString::empty();
    let code = default_config(&mut out);
    let text = take_string(free, out);
    if code != 0 {
        return Err(format!("default_config: {text}"));
    }
    let parsed: serde_json::Value = serde_json::from_str(&text)
        .map_err(|e| format!("default config is not JSON ({e}): {text}"))?;
    let serde_json::Value::Object(fields) = parsed else {
        return Err(format!("default config is not a JSON object: {text}"));
    };
    let mut tagged = serde_json::Map::new();
    tagged.insert("type".into(), name.into());
    tagged.extend(host_fields);
    tagged.extend(fields);
    Ok(serde_json::Value::Object(tagged))
}

/// Loads a native plugin and registers its factories; returns what it registered.
///
/// Every failure is one line naming the path and the cause: a missing file, a library that
/// cannot be opened, a missing symbol, another ABI version, an entry that fails or panics, a
/// vtable with a null field, a factory whose default config fails, a name already registered.
/// Registration is all or nothing. The library is never unloaded; loading the same file again
/// returns the first load's result.
pub fn load_plugin(path: &Path) -> Result<Vec<PluginInfo>> {
    let shown = path.display().to_string();
    if !path.exists() {
        return Err(MocError::plugin(format!("plugin {shown}: no such file")));
    }
    let canonical = path.canonicalize().unwrap_or_else(|_| path.to_path_buf());
    let mut loaded = LOADED.lock().unwrap_or_else(|e| e.into_inner());
    if let Some((_, result)) = loaded.iter().find(|(p, _)| *p == canonical) {
        return result.clone();
    }
    let result = load_new(path, &shown);
    loaded.push((canonical, result.clone()));
    result
}

fn load_new(path: &Path, shown: &str) -> Result<Vec<PluginInfo>> {
    let fail = |cause: String| MocError::plugin(format!("plugin {shown}: {cause}"));
    // SAFETY: loading a library runs its initialisers; that is the point of a plugin. It is
    // leaked at once: from here on its code may have run, so it is never unloaded.
    let library: &'static libloading::Library = Box::leak(Box::new(
        unsafe { libloading::Library::new(path) }
            .map_err(|e| fail(format!("cannot open library: {e}")))?,
    ));
    // The version check is the first call into the library.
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
    let mut pending = Pending::default();
    {
        // SAFETY: the symbol's type is fixed by the ABI.
        let entry: libloading::Symbol<unsafe extern "C" fn(*const HostApi) -> i32> =
            unsafe { library.get(ENTRY_SYMBOL.as_bytes()) }
                .map_err(|_| fail(format!("not a moc plugin: no `{ENTRY_SYMBOL}` symbol")))?;
        let api = HostApi {
            abi_version: ABI_VERSION,
            context: &mut pending as *mut Pending as *mut c_void,
            register_curriculum_module: register_module,
            register_teacher,
            register_env,
        };
        // SAFETY: api and pending outlive the call; the plugin catches its own panics.
        let code = unsafe { entry(&api) };
        if code != 0 {
            return Err(fail(format!("`{ENTRY_SYMBOL}` failed with code {code}")));
        }
    }

    let mut entries: Vec<RuntimePlugin> = Vec::new();
    let entry = |info: PluginInfo, factory: NativeFactory| RuntimePlugin {
        info,
        to_config: native_config_json,
        handle: std::sync::Arc::new(factory),
    };
    for vt in pending.modules {
        // SAFETY: non-null (checked by the callback) and 'static by contract.
        let (info, f) = module::ModuleFactory::check(unsafe { &*vt }, shown).map_err(fail)?;
        entries.push(entry(info, NativeFactory::Module(f)));
    }
    for vt in pending.teachers {
        // SAFETY: as above.
        let (info, f) = teacher::TeacherFactory::check(unsafe { &*vt }, shown).map_err(fail)?;
        entries.push(entry(info, NativeFactory::Teacher(f)));
    }
    for vt in pending.envs {
        // SAFETY: as above.
        let (info, f) = env::EnvFactory::check(unsafe { &*vt }, shown).map_err(fail)?;
        entries.push(entry(info, NativeFactory::Env(f)));
    }
    if entries.is_empty() {
        return Err(fail(format!("`{ENTRY_SYMBOL}` registered nothing")));
    }
    let infos = entries.iter().map(|e| e.info.clone()).collect();
    crate::registry::register_runtime(entries).map_err(fail)?;
    Ok(infos)
}

/// The factory registered as native `name` of `kind`.
pub(crate) fn factory(kind: PluginKind, name: &str) -> Result<NativeFactory> {
    crate::registry::runtime_handle(kind, name)
        .and_then(|h| h.downcast_ref::<NativeFactory>().cloned())
        .ok_or_else(|| MocError::Unknown {
            kind: kind.to_string(),
            name: name.to_string(),
            available: crate::registry::names(kind),
        })
}

/// A manifest table `{ type = NAME, fields... }` of a native plugin as the kind's typetag
/// `native` config `{ type = "native", name = NAME, config = { fields... } }` (a teacher's
/// `target` is the host's field), after the plugin checked the fields.
pub fn native_config_json(kind: PluginKind, spec: &serde_json::Value) -> Result<serde_json::Value> {
    let name = crate::registry::type_name(spec)?.to_string();
    let mut fields = match spec {
        serde_json::Value::Object(m) => m.clone(),
        other => {
            return Err(MocError::invalid(format!(
                "{kind} `{name}`: expected a table, got {other}"
            )));
        }
    };
    fields.remove("type");
    let mut tagged = serde_json::Map::new();
    tagged.insert("type".into(), "native".into());
    tagged.insert("name".into(), name.clone().into());
    match factory(kind, &name)? {
        NativeFactory::Module(f) => {
            let config = serde_json::Value::Object(fields);
            // A module is cheap to create: creating it checks the fields.
            drop(f.create(&config)?);
            tagged.insert("config".into(), config);
        }
        NativeFactory::Teacher(f) => {
            if let Some(target) = fields.remove("target") {
                tagged.insert("target".into(), target);
            }
            let config = serde_json::Value::Object(fields);
            f.check_config(&config)?;
            tagged.insert("config".into(), config);
        }
        NativeFactory::Env(f) => {
            let config = serde_json::Value::Object(fields);
            f.check_config(&config)?;
            tagged.insert("config".into(), config);
        }
    }
    Ok(serde_json::Value::Object(tagged))
}

/// The inverse of [`native_config_json`] (the registry's, which owns the layout).
pub use crate::registry::flatten_native_config;

/// Checks a config with a plugin's optional `check_config`.
pub(crate) fn check_with(
    check: Option<extern "C" fn(*const u8, usize, *mut RawString) -> i32>,
    free: extern "C" fn(RawString),
    origin: &Origin,
    config: &serde_json::Value,
) -> Result<()> {
    let Some(check) = check else {
        return Ok(());
    };
    let bytes = serde_json::to_vec(config).expect("JSON value serialises");
    let mut err = RawString::empty();
    let code = check(bytes.as_ptr(), bytes.len(), &mut err);
    let msg = take_string(free, err);
    if code != 0 {
        return Err(origin.error(format!("config: {msg}")));
    }
    Ok(())
}

/// The status of a plugin call as a result: the plugin's message on failure.
pub(crate) fn call_status(
    code: i32,
    free: extern "C" fn(RawString),
    err: RawString,
) -> std::result::Result<(), String> {
    let msg = take_string(free, err);
    match code {
        0 => Ok(()),
        1 => Err(msg),
        other => Err(format!("returned status {other} (expected 0 or 1): {msg}")),
    }
}
