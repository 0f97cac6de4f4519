//! `rigidflow inspect` and the no-argument run, on real files.

mod common;
use common::*;

/// The real rosbag2 recording: exact per-topic counts, and a plain sentence that it has
/// no RGB-D stream (the foundation check).
#[test]
fn inspect_counts_the_topics_of_a_real_rosbag2_file() {
    let log = shared_data("ros2-mcap-evo/nav2_turtlebot.mcap");
    let run = rigidflow(&["inspect", log.to_str().unwrap()]);
    assert_eq!(run.code, 0, "{}", run.stderr);
    let count = |topic: &str| -> u64 {
        let line = run
            .stdout
            .lines()
            .find(|l| l.split_whitespace().next() == Some(topic))
            .unwrap_or_else(|| panic!("no line for {topic} in\n{}", run.stdout));
        line.split_whitespace().nth(2).unwrap().parse().unwrap()
    };
    assert_eq!(count("/odom"), 2639);
    assert_eq!(count("/tf"), 5422);
    assert_eq!(count("/amcl_pose"), 135);
    assert!(run.stdout.contains("nav_msgs/msg/Odometry"));
    assert!(
        run.stdout
            .contains("RGB-D stream: none: the log has no image topics"),
        "{}",
        run.stdout
    );
}

/// `rigidflow` with no arguments does the main job on the built-in sample: all four
/// pairs processed, each with a refined camera motion of plausible size for a hand-held
/// Kinect at 15 Hz (TUM fr1 moves fast: between 0.5 and 5 cm, 1 and 6 degrees).
#[test]
fn no_arguments_runs_on_the_built_in_sample() {
    let run = rigidflow(&[]);
    assert_eq!(run.code, 0, "{}", run.stderr);
    assert!(run.stderr.contains("built-in sample"), "{}", run.stderr);
    assert!(run.stdout.contains(": 4 pairs"), "{}", run.stdout);
    let rows: Vec<Vec<f64>> = run
        .stdout
        .lines()
        .skip_while(|l| !l.starts_with("pair"))
        .skip(1)
        .take_while(|l| !l.trim().is_empty())
        .map(|l| l.split_whitespace().map(|v| v.parse().unwrap()).collect())
        .collect();
    assert_eq!(rows.len(), 4, "{}", run.stdout);
    for r in rows {
        let (cm, deg, inliers) = (r[2], r[3], r[5]);
        assert!((0.5..5.0).contains(&cm), "translation {cm} cm");
        assert!((1.0..6.0).contains(&deg), "rotation {deg}°");
        assert!(inliers > 300.0, "{inliers} inliers");
    }
}

/// Naming a topic that is not there is a clear error, not a guess.
#[test]
fn a_named_topic_that_is_missing_is_an_error() {
    let log = shared_data("ros2-mcap-evo/nav2_turtlebot.mcap");
    let run = rigidflow(&["inspect", log.to_str().unwrap(), "--color-topic", "/nope"]);
    assert_eq!(run.code, 0, "inspect still reports the log");
    assert!(
        run.stdout
            .contains("--color-topic /nope: the log has no such topic"),
        "{}",
        run.stdout
    );
}
