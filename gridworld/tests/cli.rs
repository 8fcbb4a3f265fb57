//! The `gridworld` binary as a user runs it: replay's JSON lines, rendered files, clear errors.

use std::process::Command;

use gridworld::replay::{ReplayStep, parse_actions, replay};
use gridworld::{Layout, MiniGridConfig};

const LAYOUT: &str =
    "#######\n#>.K.Z#\n#..X..#\n#.#O#G#\n#######\n\n3,1 yellow\n5,1 yellow\n3,2 red contains ball green\n";

fn gridworld(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_gridworld")).args(args).output().expect("run gridworld")
}

fn tmp(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("gridworld-cli-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d.join(name)
}

#[test]
fn replay_prints_one_json_object_per_step() {
    let path = tmp("layout.txt");
    std::fs::write(&path, LAYOUT).unwrap();
    let actions = "2,3,2,5,1,1,2,0,4,6";
    let out = gridworld(&[
        "replay",
        "--layout",
        path.to_str().unwrap(),
        "--view",
        "5",
        "--see-through",
        "false",
        "--max-steps",
        "8",
        "--actions",
        actions,
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let lines: Vec<ReplayStep> =
        String::from_utf8(out.stdout).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    let cfg = MiniGridConfig { view_size: 5, see_through: false, max_steps: 8 };
    let want = replay(&Layout::parse(LAYOUT).unwrap(), cfg, &parse_actions(actions).unwrap()).unwrap();
    assert_eq!(lines, want);
    assert_eq!(lines.len(), 11);
    assert_eq!(lines[0].action, None);
    assert_eq!(lines[2].action, Some(3));
    assert!(lines[8].truncated && !lines[7].truncated, "max_steps 8 truncates at step 8");
    let raw = gridworld(&["replay", "--layout", path.to_str().unwrap(), "--actions", ""]);
    let first = String::from_utf8(raw.stdout).unwrap();
    assert!(first.starts_with("{\"step\":0,\"action\":null,\"image\":[[["), "{first}");
}

#[test]
fn bad_input_gets_a_clear_error() {
    let path = tmp("bad.txt");
    std::fs::write(&path, "#####\n#>?.#\n#####\n").unwrap();
    let out = gridworld(&["replay", "--layout", path.to_str().unwrap()]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("line 2") && err.contains("unknown cell character"), "{err}");
    let good = tmp("good.txt");
    std::fs::write(&good, LAYOUT).unwrap();
    let out = gridworld(&["replay", "--layout", good.to_str().unwrap(), "--actions", "2,9"]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("bad action \"9\""));
    let out = gridworld(&["replay", "--layout", "/nonexistent/layout.txt"]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("reading layout /nonexistent/layout.txt"));
}

#[test]
fn render_writes_png_and_gif() {
    let path = tmp("layout2.txt");
    std::fs::write(&path, LAYOUT).unwrap();
    let png = tmp("layout.png");
    let out = gridworld(&[
        "render",
        "--layout",
        path.to_str().unwrap(),
        "--view",
        "3",
        "--out",
        png.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let bytes = std::fs::read(&png).unwrap();
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
    // 7×5 tiles of 32 px: the IHDR width and height
    assert_eq!(u32::from_be_bytes(bytes[16..20].try_into().unwrap()), 7 * 32);
    assert_eq!(u32::from_be_bytes(bytes[20..24].try_into().unwrap()), 5 * 32);
    let gif = tmp("episode.gif");
    let out =
        gridworld(&["render", "--task", "person-following", "--seed", "5", "--out", gif.to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let bytes = std::fs::read(&gif).unwrap();
    assert_eq!(&bytes[..6], b"GIF89a");
}

#[test]
fn ceiling_prints_its_table_json_line_and_csv() {
    let csv = tmp("ceiling.csv");
    let out = gridworld(&[
        "ceiling",
        "--task",
        "pf9-v2",
        "--episodes",
        "12",
        "--json",
        "--csv",
        csv.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(text.contains("| omniscient (exhaustive search) | 100.0 % |"), "{text}");
    assert!(text.contains("| (d) scripted, reactive (memoryless) | "), "{text}");
    assert!(text.contains("best follower without the leader's belief: ("), "{text}");
    assert!(text.contains("headroom (ceiling − best) "), "{text}");
    let json: serde_json::Value = serde_json::from_str(text.lines().last().unwrap()).unwrap();
    assert_eq!(json["task"], "pf9-v2");
    assert_eq!(json["episodes"], 12);
    assert_eq!(json["omniscient_escort"], 1.0);
    for k in [
        "scripted_true_pose",
        "scripted_observed",
        "scripted_blind",
        "scripted_reactive",
        "omniscient_return",
        "scripted_true_pose_return",
        "scripted_reactive_return",
        "headroom",
    ] {
        assert!(json[k].is_number(), "{k}");
    }
    let best = json["best_without_belief"].as_str().unwrap();
    assert!(["scripted_true_pose", "scripted_observed", "scripted_reactive"].contains(&best), "{best}");
    let rows = std::fs::read_to_string(&csv).unwrap();
    assert_eq!(rows.lines().count(), 13);
    // The columns before the reactive follower's keep their places; its two follow them, and
    // task v3's come last.
    let header = rows.lines().next().unwrap();
    assert_eq!(header, gridworld::task::ceiling::CSV_HEADER.join(","));
    assert!(header.starts_with(
        "episode,key,d0,omniscient_escort,omniscient_return,true_pose_escort,true_pose_return,\
         observed_escort,observed_return,blind_escort,blind_return,"
    ));
    assert!(header.contains(",blind_return,reactive_escort,reactive_return,memoryless_escort,"));
    assert!(header.ends_with(",false_belief_at_start"));
    let width = gridworld::task::ceiling::CSV_HEADER.len();
    assert_eq!(width, 22);
    assert!(rows.lines().skip(1).all(|r| r.split(',').count() == width));
    // A bad task is a clear error.
    let bad = gridworld(&["ceiling", "--task", "pf9-v9"]);
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("no task preset"));
}
