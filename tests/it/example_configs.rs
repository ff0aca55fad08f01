//! The example configurations in `config/` are valid and say what the docs say they say.

use stictiond::config::{load, DaemonConfig, SimConfig, Trigger};

fn path(name: &str) -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("config")
        .join(name)
}

#[test]
fn daemon_example_is_a_production_config() {
    let cfg: DaemonConfig = load(&path("stictiond.toml")).unwrap();
    assert_eq!(cfg.daemon.tick_period_ms, 1000.0, "production tick is 1 s");
    assert_eq!(cfg.daemon.trigger, Trigger::Tick);
    assert_eq!(cfg.loops.len(), 1);
    assert_eq!(cfg.loops[0].compensator.name(), "knocker");
}

#[test]
fn plant_examples_are_the_paper_loop() {
    for name in ["plantsim.toml", "paper.toml"] {
        let cfg: SimConfig = load(&path(name)).unwrap();
        assert_eq!((cfg.valve.s, cfg.valve.j), (5.0, 4.0), "{name}");
        assert_eq!(
            (
                cfg.process.gain,
                cfg.process.time_constant,
                cfg.process.dead_time
            ),
            (3.0, 10.0, 10.0),
            "{name}"
        );
        assert_eq!(
            (cfg.controller.kc, cfg.controller.ti),
            (0.2, 10.0),
            "{name}"
        );
        assert_eq!(cfg.run.switch_on_sample, 186, "{name}");
    }
    let paper: SimConfig = load(&path("paper.toml")).unwrap();
    assert_eq!(paper.paper.unwrap().cases.len(), 4);
}

#[test]
fn check_config_prints_the_effective_config() {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_stictiond"))
        .args(["check-config", path("stictiond.toml").to_str().unwrap()])
        .output()
        .unwrap();
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    // Defaults that the file leaves out are filled in, and the output parses as a config again.
    let again: DaemonConfig = stictiond::config::parse(&text, "check-config output").unwrap();
    assert_eq!(
        again,
        load::<DaemonConfig>(&path("stictiond.toml")).unwrap()
    );
    assert!(text.contains("sample_time"));
}
