//! `loco-eval track --quick` end to end on the shipped flat policy.

use std::process::Command;

#[test]
fn quick_track_run_prints_the_summary() {
    let o = Command::new(env!("CARGO_BIN_EXE_loco-eval"))
        .args(["track", "--quick", "--controller", "flat", "--speeds", "0.5", "--json"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let s = &v["speeds"][0];
    assert_eq!(s["trials"], 2);
    for k in ["success_rate", "tracking_error_mean", "tracking_error_std", "distance_mean_m"] {
        assert!(s[k].is_number(), "{k} missing: {v}");
    }
    assert!(s["distance_mean_m"].as_f64().unwrap() > 1.0, "{v}");
}

#[test]
fn unknown_controller_and_track_are_clear_errors() {
    let o = Command::new(env!("CARGO_BIN_EXE_loco-eval")).args(["track", "--controller", "nope", "--quick"]).output().unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("unknown controller 'nope'"));
    let o = Command::new(env!("CARGO_BIN_EXE_loco-eval")).args(["track", "--track", "/no/such.toml", "--quick"]).output().unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("/no/such.toml"));
}
