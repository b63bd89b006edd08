//! A short soak in every `cargo test`: random operator sessions through the
//! control loop on the simulator, as `roboevi soak` runs them, with no
//! violation; and its JSON as the README describes it.

use std::process::Command;

#[test]
fn a_short_soak_finds_no_violation() {
    for seed in [1, 2] {
        let out = Command::new(env!("CARGO_BIN_EXE_roboevi"))
            .args(["soak", "--sim-hours", "0.1", "--json", "--seed"])
            .arg(seed.to_string())
            .output()
            .expect("roboevi runs");
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(
            out.status.success(),
            "seed {seed}: {stdout}{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let v: serde_json::Value = serde_json::from_str(stdout.trim()).expect("one JSON object");
        assert_eq!(v["violations"], 0, "{v}");
        assert!(v["sim_seconds"].as_f64().unwrap() >= 360.0, "{v}");
        assert!(v["wall_seconds"].as_f64().unwrap() > 0.0, "{v}");
        assert!(v["handovers"].as_u64().unwrap() > 50, "{v}");
        assert!(v["actions"]["exchange done"].as_u64().unwrap() > 0, "{v}");
    }
}

/// Bad arguments are refused, naming them; nothing runs.
#[test]
fn bad_soak_arguments_are_refused_naming_them() {
    for bad in ["--sim-hours=0", "--sim-hours=nan", "--seed=-3"] {
        let out = Command::new(env!("CARGO_BIN_EXE_roboevi"))
            .args(["soak", bad])
            .output()
            .expect("roboevi runs");
        assert_eq!(out.status.code(), Some(2), "{bad}");
        let err = String::from_utf8_lossy(&out.stderr);
        let name = bad.split('=').next().unwrap();
        assert!(err.contains(name), "{bad}: {err}");
        assert!(out.stdout.is_empty(), "{bad}");
    }
}
