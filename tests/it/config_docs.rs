//! docs/config.md and the configuration types agree: every key of `DaemonConfig` and `SimConfig` is
//! documented, every documented key exists, every documented default is the real default, every
//! documented *required* key is required, and the values of every enum-valued key are listed.
//!
//! The fully populated configurations below are struct literals without `..`, and the enum lists
//! are checked by exhaustive matches: a field or variant added to the types does not compile here
//! until it is added, and then the comparison with the docs fails until it is documented.

use std::collections::{BTreeMap, BTreeSet};
use std::path::PathBuf;
use stictiond::compensator::Method;
use stictiond::config::*;
use stictiond::valve::ModelKind;

/// One documented key: its row's default and range cells.
#[derive(Debug, Clone)]
struct Row {
    default: String,
    range: String,
}

/// The documented keys of each `## ` part of docs/config.md, by part heading.
fn documented() -> BTreeMap<String, BTreeMap<String, Row>> {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("docs/config.md");
    let text = std::fs::read_to_string(&path).unwrap();
    let mut parts: BTreeMap<String, BTreeMap<String, Row>> = BTreeMap::new();
    let mut part = String::new();
    for line in text.lines() {
        if let Some(h) = line.strip_prefix("## ") {
            part = h.trim().to_string();
            continue;
        }
        if !line.starts_with("| `") {
            continue;
        }
        let cells: Vec<&str> = line.split('|').collect();
        assert_eq!(
            cells.len(),
            8,
            "a key row has six cells (no | inside a cell): {line}"
        );
        let key = cells[1].trim().trim_matches('`').to_string();
        let row = Row {
            default: cells[3].trim().to_string(),
            range: cells[5].trim().to_string(),
        };
        let old = parts
            .entry(part.clone())
            .or_default()
            .insert(key.clone(), row);
        assert!(old.is_none(), "{key} documented twice in {part}");
    }
    parts
}

/// Flattens a TOML value into dotted leaf keys with their values. Arrays of tables share one path
/// (`loop.id`). A table under a key named `compensator` is recorded as that key (a container) and
/// its fields as `compensator.FIELD`, wherever it is.
fn flatten(prefix: &str, v: &toml::Value, out: &mut BTreeMap<String, Vec<toml::Value>>) {
    match v {
        toml::Value::Table(t) => {
            for (k, child) in t {
                let path = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                if k == "compensator" {
                    out.entry(path).or_default().push(child.clone());
                    flatten("compensator", child, out);
                } else {
                    flatten(&path, child, out);
                }
            }
        }
        toml::Value::Array(a) if a.iter().all(toml::Value::is_table) && !a.is_empty() => {
            for child in a {
                flatten(prefix, child, out);
            }
        }
        other => out
            .entry(prefix.to_string())
            .or_default()
            .push(other.clone()),
    }
}

fn keys_of<T: serde::Serialize>(cfg: &T) -> BTreeMap<String, Vec<toml::Value>> {
    let mut out = BTreeMap::new();
    flatten("", &toml::Value::try_from(cfg).unwrap(), &mut out);
    out
}

/// Every compensator method with every optional field set.
fn every_method() -> Vec<Method> {
    let all = vec![
        Method::None,
        Method::Knocker {
            amplitude: 2.5,
            pulse_width: 2,
            pulse_interval: 5,
        },
        Method::Sinusoid {
            amplitude: 10.0,
            omega: Some(1.0),
            multiplier: Some(8.0),
            period: Some(40.0),
        },
        Method::ConstantReinforcement { amplitude: 1.0 },
    ];
    let mut seen = BTreeSet::new();
    for m in &all {
        // Exhaustive: a new method does not compile until it is listed above.
        let tag = match m {
            Method::None => 0,
            Method::Knocker { .. } => 1,
            Method::Sinusoid { .. } => 2,
            Method::ConstantReinforcement { .. } => 3,
        };
        seen.insert(tag);
    }
    assert_eq!(seen.len(), 4, "every method once");
    all
}

/// A daemon configuration with every key set (struct literals: no field can be forgotten).
fn full_daemon() -> DaemonConfig {
    DaemonConfig {
        daemon: DaemonSection {
            tick_period_ms: 10.0,
            trigger: Trigger::Event,
            stale_ticks: 4,
            summary_interval_s: 30.0,
            event_log_interval_s: 5.0,
            phase_lock: false,
            phase_offset: 0.25,
        },
        realtime: RealtimeConfig {
            priority: 50,
            cpu: Some(1),
            mlock: true,
            cpu_dma_latency_us: Some(0),
        },
        ipc: IpcConfig {
            namespace: "ns".into(),
            prefix: Some("p_".into()),
            root_path: Some("/run/stictiond".into()),
        },
        log: LogConfig {
            level: "debug".into(),
        },
        loops: every_method()
            .into_iter()
            .enumerate()
            .map(|(i, compensator)| LoopConfig {
                id: i as u32 + 1,
                name: format!("FIC{i}"),
                sample_time: 1.0,
                span_min: 0.0,
                span_max: 100.0,
                enabled: false,
                enable_at_seq: Some(186),
                compensator,
                auto: None,
            })
            .chain(std::iter::once(LoopConfig {
                id: 99,
                name: "AUTO".into(),
                sample_time: 1.0,
                span_min: 0.0,
                span_max: 100.0,
                enabled: true,
                enable_at_seq: None,
                compensator: Method::None,
                auto: Some(AutoConfig {
                    enabled: true,
                    apply: AutoApply::Sinusoid,
                    loop_type: stictiond::diagnosis::LoopType::Integrating,
                    window: 2000,
                    max_window: Some(8000),
                    window_periods: 4.0,
                    assess_every: 50,
                    confirm: 2,
                    period_tolerance: 0.3,
                    settle_periods: 1.0,
                    evaluate_periods: 3.0,
                    min_reduction: 0.3,
                    max_travel_ratio: 5.0,
                    lowpass_corner: 3.0,
                    min_op_amplitude: 0.2,
                    max_amplitude: 8.0,
                    backoff_s: 600.0,
                    max_rejections: 2,
                }),
            }))
            .collect(),
    }
}

/// A simulator configuration with every key set.
fn full_sim() -> SimConfig {
    SimConfig {
        run: RunConfig {
            samples: 1200,
            sample_time: 1.0,
            switch_on_sample: 186,
            loop_id: 7,
        },
        controller: ControllerConfig {
            kc: 0.2,
            ti: 10.0,
            out_min: 0.0,
            out_max: 100.0,
            bias: 50.0,
        },
        valve: ValveConfig {
            model: ModelKind::Kano,
            s: 5.0,
            j: 4.0,
            span_min: 0.0,
            span_max: 100.0,
        },
        process: ProcessConfig {
            kind: ProcessKind::Fopdt,
            gain: 3.0,
            time_constant: 10.0,
            dead_time: 10.0,
        },
        setpoint: SetpointConfig {
            value: 1.0,
            step: 2.0,
            step_at: 300,
        },
        disturbance: DisturbanceConfig {
            load_step: 1.0,
            load_step_at: 10,
            sine_amplitude: 0.5,
            sine_period: 50.0,
            square_amplitude: 0.4,
            square_period: 70.0,
            noise_std: 0.1,
            noise_seed: 42,
        },
        compensator: every_method().remove(1),
        metrics: MetricsConfig {
            window_start: 400,
            window_end: Some(1200),
        },
        paper: Some(PaperConfig {
            cases: every_method()
                .into_iter()
                .map(|compensator| PaperCase {
                    label: compensator.name().into(),
                    paper_row: PaperRow::Knocker,
                    compensator,
                })
                .collect(),
        }),
        hil: HilConfig {
            mode: HilMode::FreeRunning,
            tick_ms: 10,
            command_max_age: 3,
            lockstep_timeout_ms: 1000,
            namespace: "ns".into(),
            prefix: Some("p_".into()),
            root_path: Some("/run/stictiond".into()),
            loops: 2,
            transport: HilTransport::Modbus,
            gateway: HilGatewayConfig {
                modbus_server: "127.0.0.1:5020".into(),
                word_order: WordOrder::Little,
                modbus_base: 100,
                modbus_stride: 64,
                opcua_endpoint: "opc.tcp://127.0.0.1:4840/".into(),
                opcua_objects: vec!["FIC1".into(), "FIC2".into()],
                opcua_user: Some("dcs".into()),
                opcua_password_file: Some("plantsim-opcua.pw".into()),
                opcua_password: None,
                opcua_security_policy: "Aes256_Sha256_RsaPss".into(),
                opcua_security_mode: "Sign".into(),
                opcua_pki_dir: "/var/lib/plantsim/pki".into(),
                request_timeout_ms: 500,
            },
        },
    }
}

/// Enum-valued keys and the names of all their values (exhaustive matches keep the lists whole).
fn enum_values() -> Vec<(&'static str, Vec<String>)> {
    fn names<T: serde::Serialize>(all: &[T]) -> Vec<String> {
        all.iter()
            .map(|v| toml::Value::try_from(BTreeMap::from([("v", v)])).unwrap()["v"].to_string())
            .collect()
    }
    let trigger = [Trigger::Tick, Trigger::Event];
    for t in &trigger {
        match t {
            Trigger::Tick | Trigger::Event => {}
        }
    }
    let model = [
        ModelKind::Choudhury,
        ModelKind::Kano,
        ModelKind::He,
        ModelKind::Linear,
    ];
    for m in &model {
        match m {
            ModelKind::Choudhury | ModelKind::Kano | ModelKind::He | ModelKind::Linear => {}
        }
    }
    let process = [ProcessKind::Fopdt, ProcessKind::Integrating];
    for p in &process {
        match p {
            ProcessKind::Fopdt | ProcessKind::Integrating => {}
        }
    }
    let mode = [HilMode::Lockstep, HilMode::FreeRunning];
    for m in &mode {
        match m {
            HilMode::Lockstep | HilMode::FreeRunning => {}
        }
    }
    let transport = [
        HilTransport::Iceoryx2,
        HilTransport::Modbus,
        HilTransport::Opcua,
    ];
    for t in &transport {
        match t {
            HilTransport::Iceoryx2 | HilTransport::Modbus | HilTransport::Opcua => {}
        }
    }
    let word_order = [WordOrder::Big, WordOrder::Little];
    for w in &word_order {
        match w {
            WordOrder::Big | WordOrder::Little => {}
        }
    }
    let row = [PaperRow::None, PaperRow::Knocker, PaperRow::Sinusoid];
    for r in &row {
        match r {
            PaperRow::None | PaperRow::Knocker | PaperRow::Sinusoid => {}
        }
    }
    let apply = [AutoApply::Knocker, AutoApply::Sinusoid];
    for a in &apply {
        match a {
            AutoApply::Knocker | AutoApply::Sinusoid => {}
        }
    }
    use stictiond::diagnosis::LoopType;
    let loop_type = [
        LoopType::SelfRegulating,
        LoopType::Integrating,
        LoopType::Unknown,
    ];
    for l in &loop_type {
        match l {
            LoopType::SelfRegulating | LoopType::Integrating | LoopType::Unknown => {}
        }
    }
    let methods = every_method()
        .iter()
        .map(|m| format!("{:?}", m.name()))
        .collect();
    vec![
        ("daemon.trigger", names(&trigger)),
        ("valve.model", names(&model)),
        ("process.type", names(&process)),
        ("hil.mode", names(&mode)),
        ("hil.transport", names(&transport)),
        ("hil.gateway.word_order", names(&word_order)),
        ("paper.case.paper_row", names(&row)),
        ("compensator.method", methods),
        ("loop.auto.apply", names(&apply)),
        ("loop.auto.loop_type", names(&loop_type)),
        (
            "log.level",
            ["error", "warn", "info", "debug", "trace"]
                .iter()
                .map(|l| format!("{l:?}"))
                .collect(),
        ),
    ]
}

const DAEMON: &str = "Daemon configuration";
const SIM: &str = "Simulator configuration";
const COMP: &str = "Compensator";

fn compensator_key(k: &str) -> bool {
    k.starts_with("compensator.")
}

#[test]
fn every_key_of_the_types_is_documented_and_every_documented_key_exists() {
    let docs = documented();
    assert_eq!(
        docs.keys().cloned().collect::<BTreeSet<_>>(),
        BTreeSet::from([DAEMON.into(), SIM.into(), COMP.into()]),
        "docs/config.md has these three parts"
    );
    let mut compensator_keys = BTreeSet::new();
    for (part, keys) in [
        (DAEMON, keys_of(&full_daemon())),
        (SIM, keys_of(&full_sim())),
    ] {
        let (own, comp): (BTreeSet<String>, BTreeSet<String>) =
            keys.into_keys().partition(|k| !compensator_key(k));
        let documented: BTreeSet<String> = docs[part].keys().cloned().collect();
        let missing: Vec<_> = own.difference(&documented).collect();
        let extra: Vec<_> = documented.difference(&own).collect();
        assert!(
            missing.is_empty(),
            "keys of the {part} types missing from docs/config.md: {missing:?}"
        );
        assert!(
            extra.is_empty(),
            "keys in docs/config.md ({part}) that the types do not have: {extra:?}"
        );
        compensator_keys.extend(comp);
    }
    let documented: BTreeSet<String> = docs[COMP].keys().cloned().collect();
    assert_eq!(
        compensator_keys, documented,
        "compensator keys of the types (left) and of docs/config.md (right)"
    );
}

/// Minimal configurations: the required keys (and what validation needs), one `key = value` line
/// each. A key's default is read from the first of them that leaves it out.
const MIN_DAEMON: &str = "[[loop]]\nid = 1\n[loop.auto]\n";
const MIN_SIM: &str = "[controller]\nkc = 0.2\nti = 10.0\n[valve]\ns = 5.0\nj = 4.0\n[process]\ngain = 3.0\ntime_constant = 10.0\n";
const MIN_SIM_INTEGRATING: &str = "[controller]\nkc = 0.2\nti = 10.0\n[valve]\ns = 5.0\nj = 4.0\n[process]\ntype = \"integrating\"\ngain = 3.0\n";

/// The line of `text` that sets `leaf`, if any.
fn line_of<'a>(text: &'a str, leaf: &str) -> Option<&'a str> {
    text.lines().find(|l| l.split(" = ").next() == Some(leaf))
}

#[test]
fn documented_defaults_are_the_real_defaults_and_required_keys_are_required() {
    let docs = documented();
    let daemon = vec![(
        MIN_DAEMON,
        keys_of(&parse::<DaemonConfig>(MIN_DAEMON, "min.toml").unwrap()),
    )];
    let sim: Vec<_> = [MIN_SIM, MIN_SIM_INTEGRATING]
        .into_iter()
        .map(|t| (t, keys_of(&parse::<SimConfig>(t, "min.toml").unwrap())))
        .collect();
    for (part, minimals) in [(DAEMON, daemon), (SIM, sim)] {
        let minimal = minimals[0].0;
        let comp_rows = docs[COMP].iter();
        for (key, row) in docs[part].iter().chain(comp_rows) {
            let leaf = key.rsplit('.').next().unwrap();
            let actual = minimals
                .iter()
                .find(|(text, _)| line_of(text, leaf).is_none())
                .and_then(|(_, defaults)| defaults.get(key.as_str()))
                .map(|v| v[0].to_string());
            match row.default.as_str() {
                "required" => {
                    let line = line_of(minimal, leaf);
                    let conditional = key.starts_with("paper.case.") || compensator_key(key);
                    match line {
                        Some(line) if !conditional => {
                            let without = minimal.replacen(&format!("{line}\n"), "", 1);
                            let err = if part == DAEMON {
                                parse::<DaemonConfig>(&without, "t.toml").err()
                            } else {
                                parse::<SimConfig>(&without, "t.toml").err()
                            };
                            let err = err.unwrap_or_else(|| {
                                panic!("{key} is documented as required but loads without it")
                            });
                            assert!(
                                err.to_string().contains(&format!("missing field `{leaf}`")),
                                "{key}: {err}"
                            );
                        }
                        _ => assert!(
                            conditional,
                            "{key} is documented as required: add it to the minimal {part} here"
                        ),
                    }
                }
                "unset" => assert!(
                    actual.is_none() || compensator_key(key),
                    "{key} is documented as unset by default, but defaults to {actual:?}"
                ),
                cell => {
                    let documented = cell
                        .strip_prefix('`')
                        .and_then(|c| c.strip_suffix('`'))
                        .unwrap_or_else(|| {
                            panic!("{key}: default must be `VALUE`, required or unset: {cell:?}")
                        });
                    assert!(
                        !compensator_key(key) || key == "compensator.method",
                        "{key}: a method's field is required or unset, not {cell}"
                    );
                    assert_eq!(
                        actual.as_deref(),
                        Some(documented),
                        "{key}: documented default vs the real one"
                    );
                }
            }
        }
    }
}

#[test]
fn every_value_of_an_enum_key_is_documented() {
    let docs = documented();
    let all: BTreeMap<&String, &Row> = docs.values().flat_map(|p| p.iter()).collect();
    for (key, values) in enum_values() {
        let row = all
            .get(&key.to_string())
            .unwrap_or_else(|| panic!("{key} not documented"));
        let listed: BTreeSet<String> = row
            .range
            .split(", ")
            .map(|v| v.trim_matches('`').to_string())
            .collect();
        let values: BTreeSet<String> = values.into_iter().collect();
        assert_eq!(
            values, listed,
            "{key}: values of the type (left) and of docs/config.md (right)"
        );
    }
}

#[test]
fn the_full_configurations_load_and_the_docs_examples_check() {
    // The populated configurations are real ones once made consistent (one sinusoid frequency).
    let mut d = full_daemon();
    for l in &mut d.loops {
        if let Method::Sinusoid {
            multiplier, period, ..
        } = &mut l.compensator
        {
            (*multiplier, *period) = (None, None);
        }
    }
    let text = toml::to_string(&d).unwrap();
    assert_eq!(parse::<DaemonConfig>(&text, "full.toml").unwrap(), d);
    let mut s = full_sim();
    for c in &mut s.paper.as_mut().unwrap().cases {
        if let Method::Sinusoid { omega, .. } = &mut c.compensator {
            *omega = None;
        }
    }
    let text = toml::to_string(&s).unwrap();
    assert_eq!(parse::<SimConfig>(&text, "full.toml").unwrap(), s);
}

#[test]
fn documented_compensator_fields_are_required_or_optional_as_the_type_says() {
    #[derive(serde::Deserialize)]
    struct Wrapper {
        #[allow(dead_code)]
        compensator: Method,
    }
    let docs = documented();
    for m in every_method() {
        let table = toml::Value::try_from(&m).unwrap();
        let table = table.as_table().unwrap();
        for field in table.keys().filter(|f| *f != "method") {
            let mut without = table.clone();
            without.remove(field);
            let doc = format!("compensator = {}", toml::Value::Table(without));
            let required = toml::from_str::<Wrapper>(&doc).is_err();
            let key = format!("compensator.{field}");
            let row = &docs[COMP][&key];
            assert_eq!(
                row.default,
                if required { "required" } else { "unset" },
                "{key} in method {}",
                m.name()
            );
        }
    }
}
