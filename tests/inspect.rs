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

/// `rigidflow` with no arguments does its job on the built-in sample.
#[test]
fn no_arguments_runs_on_the_built_in_sample() {
    let run = rigidflow(&[]);
    assert_eq!(run.code, 0, "{}", run.stderr);
    assert!(run.stdout.contains("built-in sample"), "{}", run.stdout);
    assert!(run.stdout.contains("pairs        5"), "{}", run.stdout);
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
