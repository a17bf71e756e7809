//! The plugin registry: compiled-in plugins register with [`register_plugin!`]
//! (`inventory`), native plugins register at run time through the C ABI ([`crate::native`]).
//! Configs are `#[typetag::serde]` trait objects named by `type`.

use std::sync::RwLock;

use serde::{Deserialize, Serialize};

use crate::error::{MocError, Result};

/// The kinds of plugin.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PluginKind {
    /// An environment ([`crate::env::EnvConfig`]).
    Env,
    /// A MOC curriculum module ([`crate::curriculum::CurriculumModuleConfig`]).
    CurriculumModule,
    /// A whole curriculum ([`crate::curriculum::CurriculumConfig`]).
    Curriculum,
    /// A task-level teacher ([`crate::teacher::TeacherConfig`]).
    Teacher,
    /// An agent ([`crate::agent::AgentConfig`]).
    Agent,
    /// An outer objective ([`crate::curriculum::ObjectiveConfig`]).
    Objective,
}

impl PluginKind {
    /// Every kind, in listing order.
    pub const ALL: [PluginKind; 6] = [
        Self::Env,
        Self::CurriculumModule,
        Self::Curriculum,
        Self::Teacher,
        Self::Agent,
        Self::Objective,
    ];

    /// The kebab-case name (`curriculum-module`, ...).
    pub fn as_str(&self) -> &'static str {
        match self {
            Self::Env => "env",
            Self::CurriculumModule => "curriculum-module",
            Self::Curriculum => "curriculum",
            Self::Teacher => "teacher",
            Self::Agent => "agent",
            Self::Objective => "objective",
        }
    }
}

impl std::fmt::Display for PluginKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A compiled-in plugin, submitted with [`register_plugin!`].
pub struct Registration {
    /// Kind.
    pub kind: PluginKind,
    /// Name, the `type` a manifest uses.
    pub name: &'static str,
    /// One-line description.
    pub description: &'static str,
    /// The default config as JSON (with its `type` field).
    pub default_config: fn() -> serde_json::Value,
    /// A test fake ([`register_test_plugin!`]): usable by name, not listed by `moc plugins`.
    pub test_only: bool,
}

inventory::collect!(Registration);

/// Registers a compiled-in plugin: its config type must implement `Default`, `Serialize` and
/// the kind's config trait under `#[typetag::serde(name = NAME)]` with the same `NAME` (checked
/// by [`verify`] before the first config is read: a mismatch is an error naming the plugin).
///
/// ```ignore
/// moc_api::register_plugin!(Teacher, "random", RandomConfig, "uniform tasks over the box");
/// ```
#[macro_export]
macro_rules! register_plugin {
    ($kind:ident, $name:literal, $config:ty, $description:literal) => {
        $crate::inventory::submit! {
            $crate::registry::Registration {
                kind: $crate::registry::PluginKind::$kind,
                name: $name,
                description: $description,
                default_config: || $crate::registry::tagged_default::<$config>($name),
                test_only: false,
            }
        }
    };
}

/// Registers a test fake like [`register_plugin!`]: usable by name in manifests and tests, but
/// not listed by `moc plugins` (e.g. the test kit's `testkit/fake-env`).
#[macro_export]
macro_rules! register_test_plugin {
    ($kind:ident, $name:literal, $config:ty, $description:literal) => {
        $crate::inventory::submit! {
            $crate::registry::Registration {
                kind: $crate::registry::PluginKind::$kind,
                name: $name,
                description: $description,
                default_config: || $crate::registry::tagged_default::<$config>($name),
                test_only: true,
            }
        }
    };
}

/// The default of `C` serialised to JSON with `"type": name` first (used by
/// [`register_plugin!`]).
pub fn tagged_default<C: Default + Serialize>(name: &str) -> serde_json::Value {
    let mut out = serde_json::Map::new();
    out.insert("type".into(), serde_json::Value::String(name.into()));
    if let serde_json::Value::Object(fields) =
        serde_json::to_value(C::default()).expect("default config serialises")
    {
        out.extend(fields);
    }
    serde_json::Value::Object(out)
}

/// Where a plugin came from.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PluginSource {
    /// Compiled into this binary.
    Builtin,
    /// Loaded from a native library at this path.
    Native(String),
}

/// A listed plugin.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PluginInfo {
    /// Kind.
    pub kind: PluginKind,
    /// Name.
    pub name: String,
    /// One-line description.
    pub description: String,
    /// Default config as JSON.
    pub config: serde_json::Value,
    /// Origin.
    pub source: PluginSource,
    /// A test fake, not listed by `moc plugins`.
    pub test_only: bool,
}

/// A plugin registered at run time (a native library's: `crate::native::host` registers its
/// factories here; the registry never calls the loader). The registry keeps its listing, the
/// function that turns its manifest table into the kind's config, and the loader's own handle.
pub struct RuntimePlugin {
    /// Its listing (kind, name, source, ...).
    pub info: PluginInfo,
    /// A manifest table `{ type = NAME, fields... }` as the kind's typetag config JSON (the
    /// plugin checks the fields); [`typed_config`] calls it for this plugin's tables.
    pub to_config: fn(PluginKind, &serde_json::Value) -> Result<serde_json::Value>,
    /// Whatever the registering loader needs to create instances (read back with
    /// [`runtime_handle`]).
    pub handle: std::sync::Arc<dyn std::any::Any + Send + Sync>,
}

static RUNTIME: RwLock<Vec<RuntimePlugin>> = RwLock::new(Vec::new());

/// Registers `plugins` all or nothing: an error (`KIND `NAME` is already registered`, naming
/// the library that holds it) if one's name is compiled in, registered before, or repeated.
pub fn register_runtime(plugins: Vec<RuntimePlugin>) -> std::result::Result<(), String> {
    let mut table = RUNTIME.write().unwrap_or_else(|e| e.into_inner());
    for (i, p) in plugins.iter().enumerate() {
        let (kind, name) = (p.info.kind, &p.info.name);
        let builtin = inventory::iter::<Registration>
            .into_iter()
            .any(|r| r.kind == kind && r.name == name);
        let repeated = plugins[..i]
            .iter()
            .any(|q| q.info.kind == kind && q.info.name == *name);
        if builtin || repeated {
            return Err(format!("{kind} `{name}` is already registered"));
        }
        if let Some(other) = table
            .iter()
            .find(|n| n.info.kind == kind && n.info.name == *name)
        {
            let from = match &other.info.source {
                PluginSource::Native(p) => p.clone(),
                PluginSource::Builtin => "the host".into(),
            };
            return Err(format!("{kind} `{name}` is already registered (by {from})"));
        }
    }
    table.extend(plugins);
    Ok(())
}

/// The handle that the loader registered with run-time plugin `name` of `kind`.
pub fn runtime_handle(
    kind: PluginKind,
    name: &str,
) -> Option<std::sync::Arc<dyn std::any::Any + Send + Sync>> {
    RUNTIME
        .read()
        .unwrap_or_else(|e| e.into_inner())
        .iter()
        .find(|e| e.info.kind == kind && e.info.name == name)
        .map(|e| e.handle.clone())
}

/// The config function of run-time plugin `name` of `kind`, if it is one.
fn runtime_to_config(
    kind: PluginKind,
    name: &str,
) -> Option<fn(PluginKind, &serde_json::Value) -> Result<serde_json::Value>> {
    RUNTIME
        .read()
        .expect("native registry lock")
        .iter()
        .find(|e| e.info.kind == kind && e.info.name == name)
        .map(|e| e.to_config)
}

/// Every registered plugin (compiled-in, test fakes included, and native), sorted by kind then
/// name. `moc plugins` shows those without [`PluginInfo::test_only`].
pub fn plugins() -> Vec<PluginInfo> {
    let mut out: Vec<PluginInfo> = inventory::iter::<Registration>
        .into_iter()
        .map(|r| PluginInfo {
            kind: r.kind,
            name: r.name.to_string(),
            description: r.description.to_string(),
            config: (r.default_config)(),
            source: PluginSource::Builtin,
            test_only: r.test_only,
        })
        .collect();
    out.extend(
        RUNTIME
            .read()
            .expect("native registry lock")
            .iter()
            .map(|e| e.info.clone()),
    );
    out.sort_by(|a, b| (a.kind, &a.name).cmp(&(b.kind, &b.name)));
    out
}

/// Names registered for `kind`, sorted.
pub fn names(kind: PluginKind) -> Vec<String> {
    let mut v: Vec<String> = inventory::iter::<Registration>
        .into_iter()
        .filter(|r| r.kind == kind)
        .map(|r| r.name.to_string())
        .chain(
            RUNTIME
                .read()
                .expect("native registry lock")
                .iter()
                .filter(|e| e.info.kind == kind)
                .map(|e| e.info.name.clone()),
        )
        .collect();
    v.sort();
    v.dedup();
    v
}

/// Whether `name` is a native plugin of `kind`.
pub fn is_native(kind: PluginKind, name: &str) -> bool {
    RUNTIME
        .read()
        .expect("native registry lock")
        .iter()
        .any(|e| e.info.kind == kind && e.info.name == name)
}

/// The `type` of a config table; an error naming the field when it is missing.
pub fn type_name(spec: &serde_json::Value) -> Result<&str> {
    match spec.get("type") {
        Some(serde_json::Value::String(s)) => Ok(s),
        Some(other) => Err(MocError::invalid(format!(
            "type: expected a string, got {other}"
        ))),
        None => Err(MocError::invalid(
            "type: missing (every plugin config names its `type`)",
        )),
    }
}

/// Checks that `spec`'s `type` is registered for `kind`, then deserialises it into the
/// kind's typetag config `Box<T>` (a native plugin's table becomes the kind's `native` config,
/// checked by the plugin). Errors name the field path and the valid choices. The first call
/// runs [`verify`]; a broken registration then fails every call with its error.
pub fn typed_config<T: ?Sized>(kind: PluginKind, spec: &serde_json::Value) -> Result<Box<T>>
where
    Box<T>: serde::de::DeserializeOwned,
{
    typed_config_at(kind, spec).map_err(ConfigError::into_error)
}

/// Why a plugin config table does not deserialise: the field path inside the table where it
/// fails (`type`, `fit_rate`, `em.tol`; empty for the table as a whole) and the error.
#[derive(Clone, Debug, PartialEq)]
pub struct ConfigError {
    /// Field path inside the table (empty: the table itself).
    pub field: String,
    /// What is wrong (an [`MocError::Unknown`] for an unregistered `type`).
    pub error: MocError,
}

impl ConfigError {
    /// The error as one [`MocError`] naming the field, as [`typed_config`] returns it.
    pub fn into_error(self) -> MocError {
        match self.error {
            unknown @ MocError::Unknown { .. } => unknown,
            other if self.field.is_empty() || self.field == "type" => other,
            other => {
                let (head, inner) = match other.to_string().split_once(": ") {
                    Some((head, inner)) => (head.to_string(), inner.to_string()),
                    None => (String::new(), other.to_string()),
                };
                MocError::invalid(format!("{head}: field `{}`: {inner}", self.field))
            }
        }
    }
}

/// [`typed_config`] with the failing field kept apart from the message, for callers that report
/// field paths of their own (the manifest validator).
pub fn typed_config_at<T: ?Sized>(
    kind: PluginKind,
    spec: &serde_json::Value,
) -> std::result::Result<Box<T>, ConfigError>
where
    Box<T>: serde::de::DeserializeOwned,
{
    let at = |field: &str, error: MocError| ConfigError {
        field: field.to_string(),
        error,
    };
    static VERIFIED: std::sync::OnceLock<Result<()>> = std::sync::OnceLock::new();
    VERIFIED
        .get_or_init(verify)
        .clone()
        .map_err(|e| at("", e))?;
    let name = type_name(spec).map_err(|e| at("type", e))?;
    let available = names(kind);
    if !available.iter().any(|n| n == name) {
        return Err(at(
            "type",
            MocError::Unknown {
                kind: kind.to_string(),
                name: name.to_string(),
                available,
            },
        ));
    }
    if let Some(to_config) = runtime_to_config(kind, name) {
        let tagged = to_config(kind, spec).map_err(|e| {
            // The plugin checks its table as a whole: find the field that fails on its own.
            let field = native_failing_field(kind, name, spec, to_config).unwrap_or_default();
            at(&field, e)
        })?;
        return serde_json::from_value::<Box<T>>(tagged)
            .map_err(|e| at("", MocError::invalid(format!("{kind} `{name}`: {e}"))));
    }
    serde_path_to_error::deserialize::<_, Box<T>>(spec.clone()).map_err(|e| {
        let path = e.path().to_string();
        let inner = e.into_inner().to_string();
        let field = if path == "." || path.is_empty() {
            // typetag buffers the table, which hides the path: find the field that fails on
            // its own.
            failing_field::<T>(name, spec).unwrap_or_default()
        } else {
            path
        };
        at(
            &field,
            MocError::invalid(format!("{kind} `{name}`: {inner}")),
        )
    })
}

fn native_failing_field(
    kind: PluginKind,
    name: &str,
    spec: &serde_json::Value,
    to_config: fn(PluginKind, &serde_json::Value) -> Result<serde_json::Value>,
) -> Option<String> {
    let fields = spec.as_object()?;
    fields
        .iter()
        .filter(|(k, _)| *k != "type")
        .find_map(|(k, v)| {
            let alone = serde_json::json!({ "type": name, k.as_str(): v });
            to_config(kind, &alone).is_err().then(|| k.clone())
        })
}

fn failing_field<T: ?Sized>(name: &str, spec: &serde_json::Value) -> Option<String>
where
    Box<T>: serde::de::DeserializeOwned,
{
    let fields = spec.as_object()?;
    fields
        .iter()
        .filter(|(k, _)| *k != "type")
        .find_map(|(k, v)| {
            let alone = serde_json::json!({ "type": name, k.as_str(): v });
            serde_json::from_value::<Box<T>>(alone)
                .is_err()
                .then(|| k.clone())
        })
}

/// A config as its JSON, with `type` and every field (defaults filled) — the round trip of
/// [`typed_config`] (a native plugin's config comes back as `{ type = NAME, fields... }`).
pub fn config_json<T: ?Sized + Serialize>(config: &T) -> Result<serde_json::Value> {
    let json =
        serde_json::to_value(config).map_err(|e| MocError::invalid(format!("config: {e}")))?;
    #[cfg(feature = "tensor")]
    let json = flatten_native_config(json);
    Ok(json)
}

/// The inverse of the native loader's table -> config step, for display and round trips: a
/// serialised `native` config `{ type = "native", name = NAME, config = { fields... } }` (a
/// teacher's `target` beside them) becomes `{ type = NAME, fields... }`; any other JSON is
/// returned unchanged.
pub fn flatten_native_config(json: serde_json::Value) -> serde_json::Value {
    let serde_json::Value::Object(mut m) = json else {
        return json;
    };
    if m.get("type").and_then(|t| t.as_str()) != Some("native") {
        return serde_json::Value::Object(m);
    }
    let (Some(serde_json::Value::String(name)), Some(serde_json::Value::Object(config))) =
        (m.remove("name"), m.remove("config"))
    else {
        return serde_json::Value::Object(m);
    };
    let mut out = serde_json::Map::new();
    out.insert("type".into(), name.into());
    if let Some(target) = m.remove("target") {
        out.insert("target".into(), target);
    }
    out.extend(config);
    serde_json::Value::Object(out)
}

/// Checks every compiled-in registration: one name per kind, a default config that is a table
/// whose `type` is the registered name, and the typetag name of the config type equal to the
/// registered name (the default config deserialises through the kind's trait and serialises
/// back unchanged). The error names the plugin and the fix.
pub fn verify() -> Result<()> {
    verify_registrations(inventory::iter::<Registration>)
}

fn verify_registrations<'a>(regs: impl IntoIterator<Item = &'a Registration>) -> Result<()> {
    let mut seen = std::collections::BTreeSet::new();
    for r in regs {
        if !seen.insert((r.kind, r.name)) {
            return Err(MocError::invalid(format!(
                "{} `{}` is registered twice (two register_plugin! with one name)",
                r.kind, r.name
            )));
        }
        let default = (r.default_config)();
        if default.get("type").and_then(|t| t.as_str()) != Some(r.name) {
            return Err(MocError::invalid(format!(
                "{} `{}`: the default config is not a table with `type = \"{}\"` (its config must serialise as a struct)",
                r.kind, r.name, r.name
            )));
        }
        let back = round_trip(r.kind, &default).map_err(|e| {
            MocError::invalid(format!(
                "{} `{}`: its config does not deserialise under the registered name ({e}); the config's #[typetag::serde(name = ...)] must be \"{}\"",
                r.kind, r.name, r.name
            ))
        })?;
        if back != default {
            return Err(MocError::invalid(format!(
                "{} `{}`: the config under typetag name \"{}\" is another type than the registered one (default {default} came back as {back})",
                r.kind, r.name, r.name
            )));
        }
    }
    Ok(())
}

/// Deserialises a config table through `kind`'s typetag trait and serialises it back.
fn round_trip(
    kind: PluginKind,
    v: &serde_json::Value,
) -> std::result::Result<serde_json::Value, String> {
    fn via<T: ?Sized + Serialize>(
        v: &serde_json::Value,
    ) -> std::result::Result<serde_json::Value, String>
    where
        Box<T>: serde::de::DeserializeOwned,
    {
        let config: Box<T> = serde_json::from_value(v.clone()).map_err(|e| e.to_string())?;
        serde_json::to_value(&*config).map_err(|e| e.to_string())
    }
    match kind {
        PluginKind::Env => via::<dyn crate::env::EnvConfig>(v),
        PluginKind::Teacher => via::<dyn crate::teacher::TeacherConfig>(v),
        #[cfg(feature = "tensor")]
        PluginKind::Agent => via::<dyn crate::agent::AgentConfig>(v),
        #[cfg(feature = "tensor")]
        PluginKind::Curriculum => via::<dyn crate::curriculum::CurriculumConfig>(v),
        #[cfg(feature = "tensor")]
        PluginKind::CurriculumModule => via::<dyn crate::curriculum::CurriculumModuleConfig>(v),
        #[cfg(feature = "tensor")]
        PluginKind::Objective => via::<dyn crate::curriculum::ObjectiveConfig>(v),
        // Without the tensor half these traits do not exist; nothing can implement them.
        #[cfg(not(feature = "tensor"))]
        _ => Ok(v.clone()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::teacher::{Teacher, TeacherConfig, TeacherInit};

    #[derive(Debug, Default, Serialize, Deserialize)]
    #[serde(default, deny_unknown_fields)]
    struct Named {
        width: u32,
    }

    #[typetag::serde(name = "registry-test/right")]
    impl TeacherConfig for Named {
        fn build(&self, _: &TeacherInit) -> Result<Box<dyn Teacher>> {
            Err(MocError::invalid("not built in this test"))
        }
    }

    fn reg(name: &'static str, default_config: fn() -> serde_json::Value) -> Registration {
        Registration {
            kind: PluginKind::Teacher,
            name,
            description: "",
            default_config,
            test_only: false,
        }
    }

    #[test]
    fn verify_catches_a_typetag_name_that_differs_from_the_registered_name() {
        let right = reg("registry-test/right", || {
            tagged_default::<Named>("registry-test/right")
        });
        assert!(verify_registrations([&right]).is_ok());

        // register_plugin!(Teacher, "registry-test/wrong", Named, ...) with the typetag name
        // "registry-test/right": the manifest name would never deserialise.
        let wrong = reg("registry-test/wrong", || {
            tagged_default::<Named>("registry-test/wrong")
        });
        let err = verify_registrations([&wrong]).unwrap_err().to_string();
        assert!(
            err.contains("teacher `registry-test/wrong`")
                && err.contains("#[typetag::serde(name = ...)] must be \"registry-test/wrong\""),
            "{err}"
        );

        let twice = verify_registrations([&right, &right])
            .unwrap_err()
            .to_string();
        assert!(twice.contains("registered twice"), "{twice}");

        let untyped = reg("registry-test/right", || serde_json::json!([1, 2]));
        let err = verify_registrations([&untyped]).unwrap_err().to_string();
        assert!(err.contains("not a table"), "{err}");
    }

    #[test]
    fn every_compiled_in_registration_of_this_crate_verifies() {
        verify().unwrap();
        let fakes: Vec<_> = plugins().into_iter().filter(|p| p.test_only).collect();
        assert!(
            fakes.iter().any(|p| p.name == "testkit/fake-env"),
            "{fakes:?}"
        );
    }
}
