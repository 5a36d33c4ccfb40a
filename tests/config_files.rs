//! Configuration: defaults equal the files under config/, valid fixtures load, and every
//! invalid fixture is refused with a one-line error naming the file, the key and the reason.

use fsvd::config::*;
use std::path::{Path, PathBuf};

const FIXTURES: &str = "tests/fixtures/config";

fn fixtures(prefix: &str) -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(FIXTURES)
        .expect("fixture folder")
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with(prefix))
        })
        .collect();
    files.sort();
    assert!(!files.is_empty(), "no {prefix}* fixtures");
    files
}

#[test]
fn built_in_defaults_are_the_files_under_config() {
    let from_files =
        RunConfig::load(Path::new("config/scenarios/reference-flight-v1.toml")).expect("config files load");
    let builtin = RunConfig::builtin("reference-flight-v1").expect("built-in");
    assert_eq!(from_files, builtin);
    assert_eq!(builtin.vehicle, VehicleConfig::default());
    assert_eq!(builtin.sensors, SensorsConfig::default());
    assert_eq!(builtin.controller, ControllerConfig::default());
    assert_eq!(builtin.scenario.origin, OriginConfig::default());
    assert_eq!(builtin.scenario.duration_s, 100.0);
    assert_eq!(builtin.scenario.actuator_noise_v, 0.0);
    // Table 4.1, spot checks.
    assert_eq!(builtin.vehicle.mass_kg, 1.4770);
    assert_eq!(builtin.vehicle.thrust_ct0, 1.5278e-5);
    assert_eq!(builtin.vehicle.battery_v, 14.8);
}

#[test]
fn built_in_takeoff_landing_is_its_file() {
    let from_files = RunConfig::load(Path::new("config/scenarios/takeoff-landing-v1.toml")).expect("config files load");
    let builtin = RunConfig::builtin("takeoff-landing-v1").expect("built-in");
    assert_eq!(from_files, builtin);
    assert_eq!(builtin.scenario.trajectory, TrajectoryKind::TakeoffLandingV1);
    assert_eq!(builtin.scenario.duration_s, 130.0);
    assert_eq!(builtin.scenario.evaluation_window_s, [10.0, 130.0]);
    // The same vehicle, sensors and controller as the reproduction.
    let reference = RunConfig::builtin("reference-flight-v1").expect("built-in");
    assert_eq!(
        (&builtin.vehicle, &builtin.sensors, &builtin.controller),
        (&reference.vehicle, &reference.sensors, &reference.controller)
    );
}

/// Every shipped scenario is a built-in name, the same configuration as its files.
#[test]
fn every_shipped_scenario_is_a_built_in_name() {
    let mut shipped: Vec<String> = std::fs::read_dir("config/scenarios")
        .expect("config/scenarios")
        .filter_map(|e| e.ok()?.path().file_stem()?.to_str().map(str::to_string))
        .collect();
    shipped.sort();
    let mut names: Vec<&str> = fsvd::config::BUILTIN_SCENARIOS.to_vec();
    names.sort();
    assert_eq!(shipped, names);
    for name in names {
        let from_files =
            RunConfig::load(Path::new(&format!("config/scenarios/{name}.toml"))).expect("config files load");
        assert_eq!(RunConfig::resolve(name).expect("a built-in name"), from_files, "{name}");
    }
}

#[test]
fn valid_fixtures_load() {
    for path in fixtures("valid-") {
        let cfg = RunConfig::load(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        assert!(!cfg.scenario.name.is_empty());
    }
    let noisy = RunConfig::load(Path::new("tests/fixtures/config/valid-short-noisy.toml")).expect("loads");
    assert_eq!(noisy.sensors.gps.rate_hz, 10.0);
    assert_eq!(
        noisy.sensors.imu,
        SensorsConfig::default().imu,
        "unnamed keys keep their defaults"
    );
    assert_eq!(noisy.scenario.seed, 7);
}

#[test]
fn invalid_fixtures_are_refused_with_file_key_and_reason_on_one_line() {
    for path in fixtures("invalid-") {
        let text = std::fs::read_to_string(&path).expect("fixture");
        let expect = text
            .lines()
            .find_map(|l| l.strip_prefix("# expect: "))
            .unwrap_or_else(|| panic!("{} has no `# expect:` line", path.display()));
        let err = RunConfig::load(&path)
            .expect_err(&format!("{} was accepted", path.display()))
            .to_string();
        assert!(
            err.contains(expect),
            "{}: error `{err}` lacks `{expect}`",
            path.display()
        );
        assert!(!err.contains('\n'), "{}: error spans lines: {err}", path.display());
        assert!(err.contains(".toml"), "{}: error names no file: {err}", path.display());
    }
}

#[test]
fn scenarios_resolve_by_name_or_path() {
    assert!(RunConfig::resolve("reference-flight-v1").is_ok());
    assert!(RunConfig::resolve("config/scenarios/reference-flight-v1.toml").is_ok());
    let err = RunConfig::resolve("figure-eight")
        .expect_err("unknown name accepted")
        .to_string();
    assert!(
        err.contains("unknown scenario `figure-eight`") && err.contains("reference-flight-v1"),
        "{err}"
    );
    let err = RunConfig::resolve("nowhere/missing.toml")
        .expect_err("missing file accepted")
        .to_string();
    assert!(err.contains("nowhere/missing.toml: cannot read"), "{err}");
}

#[test]
fn a_run_config_survives_its_own_toml_dump() {
    let cfg = RunConfig::builtin("reference-flight-v1").expect("built-in");
    let back: RunConfig = toml::from_str(&cfg.to_toml()).expect("dump parses");
    assert_eq!(back, cfg);
}

#[test]
fn a_recorded_run_config_loads_as_a_scenario_file_and_is_validated() {
    let dir = tempfile::tempdir().expect("tempdir");
    let cfg = RunConfig::builtin("reference-flight-v1").expect("built-in");
    let path = dir.path().join("recorded.toml");
    std::fs::write(&path, cfg.to_toml()).expect("write");
    assert_eq!(RunConfig::resolve(&path.display().to_string()).expect("loads"), cfg);
    // A recorded configuration is checked like any other: a wrong key or value is named.
    let bad = cfg.to_toml().replace("thrust_ct0 =", "thrust_c0 =");
    std::fs::write(&path, bad).expect("write");
    let e = RunConfig::load(&path).expect_err("unknown key").to_string();
    assert!(e.contains("thrust_c0") && !e.contains('\n'), "{e}");
    let mut negative = cfg.clone();
    negative.vehicle.motor_inertia_kgm2 = -1.0;
    std::fs::write(&path, negative.to_toml()).expect("write");
    let e = RunConfig::load(&path).expect_err("negative inertia").to_string();
    assert!(e.contains("vehicle.motor_inertia_kgm2"), "{e}");
}

#[test]
fn a_long_offending_key_or_value_is_cut_in_the_message() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("huge.toml");
    for (text, names) in [
        (
            format!("name = \"huge\"\n{} = 1.0\n", "k".repeat(10_000_000)),
            "unknown field",
        ),
        (
            format!("name = \"huge\"\nduration_s = \"{}\"\n", "v".repeat(1_000_000)),
            "`duration_s`",
        ),
    ] {
        std::fs::write(&path, text).expect("write");
        let e = RunConfig::load(&path).expect_err("accepted").to_string();
        assert!(e.contains(names) && e.contains('…'), "{}", &e[..e.len().min(300)]);
        assert!(e.len() < 600, "{} characters: {}…", e.len(), &e[..300]);
    }
}
