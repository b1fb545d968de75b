//! SampleBatch decoding and the stop rules.

use ddpg::Minibatch;
use learner::batch::{decode_batch, encode_batch, BatchError};
use learner::episodes::StopWindow;
use learner::trainer::stop_rule;
use learner::StopReason;
use proto::sections::LearnerSection;

fn minibatch(rows: usize) -> Minibatch {
    let mut batch = Minibatch::with_capacity(rows, 4, 2);
    for row in 0..rows {
        let base = row as f32;
        batch.push(&[base, 0.1, 0.2, 0.3], &[0.2, -0.1], base * 0.5, &[0.3, 0.2, 0.1, base], row % 2 == 1);
    }
    batch
}

/// Decodes `edit(encode(3 rows))` against obs_dim 4, action_dim 2, 8 rows at most.
fn check(edit: impl FnOnce(&mut proto::v1::SampleBatch), expected: Result<(), BatchError>) {
    let source = minibatch(3);
    let mut wire = encode_batch(&source, 4, 2);
    edit(&mut wire);
    let mut out = Minibatch::with_capacity(8, 4, 2);
    out.push(&[9.0; 4], &[9.0; 2], 9.0, &[9.0; 4], false); // stale contents are cleared
    let result = decode_batch(&wire, 4, 2, 8, &mut out);
    assert_eq!(result, expected);
    match expected {
        Ok(()) if wire.count == 0 => assert!(out.is_empty()),
        Ok(()) => assert_eq!(out, source),
        Err(_) => assert!(out.is_empty(), "a refused batch leaves the minibatch empty"),
    }
}

#[test]
fn a_good_batch_round_trips() {
    check(|_| {}, Ok(()));
}

#[test]
fn a_batch_with_no_rows_only_carries_episodes() {
    check(
        |b| {
            b.count = 0;
            b.obs.clear();
        },
        Ok(()),
    );
}

#[test]
fn wrong_lengths_dimensions_and_values_are_errors() {
    check(|b| b.obs.truncate(47), Err(BatchError::Length { column: "obs", count: 3, expected: 48, found: 47 }));
    check(
        |b| b.next_obs = bytes::Bytes::new(),
        Err(BatchError::Length { column: "next_obs", count: 3, expected: 48, found: 0 }),
    );
    check(
        |b| b.action = bytes::Bytes::from(vec![0u8; 25]),
        Err(BatchError::Length { column: "action", count: 3, expected: 24, found: 25 }),
    );
    check(
        |b| b.reward = bytes::Bytes::from(vec![0u8; 8]),
        Err(BatchError::Length { column: "reward", count: 3, expected: 12, found: 8 }),
    );
    check(
        |b| b.terminal = bytes::Bytes::from(vec![0u8; 2]),
        Err(BatchError::Length { column: "terminal", count: 3, expected: 3, found: 2 }),
    );
    check(
        |b| b.policy_version = vec![1],
        Err(BatchError::Length { column: "policy_version", count: 3, expected: 24, found: 8 }),
    );
    check(|b| b.obs_dim = 5, Err(BatchError::Dimension { field: "obs_dim", expected: 4, found: 5 }));
    check(|b| b.action_dim = 1, Err(BatchError::Dimension { field: "action_dim", expected: 2, found: 1 }));
    check(|b| b.count = 9, Err(BatchError::TooManyRows { count: 9, max: 8 }));
    check(|b| b.count = 4, Err(BatchError::Length { column: "terminal", count: 4, expected: 4, found: 3 }));
    check(|b| b.terminal = bytes::Bytes::from(vec![0u8, 2, 1]), Err(BatchError::TerminalFlag { row: 1, value: 2 }));
    check(
        |b| {
            let mut reward = b.reward.to_vec();
            reward[8..12].copy_from_slice(&f32::NAN.to_le_bytes());
            b.reward = reward.into();
        },
        Err(BatchError::NonFinite { column: "reward", row: 2 }),
    );
}

#[test]
fn prioritized_batches_carry_a_key_and_a_weight_in_0_1_per_row() {
    let mut source = minibatch(3);
    source.weight = vec![1.0, 0.25, 0.5];
    let wire = encode_batch(&source, 4, 2);
    let mut out = Minibatch::with_capacity(8, 4, 2);
    assert_eq!(decode_batch(&wire, 4, 2, 8, &mut out), Ok(()));
    assert_eq!(out, source);
    let refused = |edit: &dyn Fn(&mut proto::v1::SampleBatch), expected: BatchError| {
        let mut bad = wire.clone();
        edit(&mut bad);
        let mut out = Minibatch::with_capacity(8, 4, 2);
        assert_eq!(decode_batch(&bad, 4, 2, 8, &mut out), Err(expected));
        assert!(out.is_empty(), "a refused batch leaves the minibatch empty");
    };
    refused(
        &|b| b.key.pop().map(drop).unwrap(),
        BatchError::Length { column: "key", count: 3, expected: 24, found: 16 },
    );
    refused(&|b| b.key.clear(), BatchError::Length { column: "key", count: 3, expected: 24, found: 0 });
    refused(
        &|b| b.weight = bytes::Bytes::from(vec![0u8; 8]),
        BatchError::Length { column: "weight", count: 3, expected: 12, found: 8 },
    );
    let with_weights =
        |w: [f32; 3]| -> bytes::Bytes { w.iter().flat_map(|v| v.to_le_bytes()).collect::<Vec<u8>>().into() };
    refused(&|b| b.weight = with_weights([1.0, 0.0, 0.5]), BatchError::Weight { row: 1 });
    refused(&|b| b.weight = with_weights([1.0, 0.5, 1.5]), BatchError::Weight { row: 2 });
    refused(&|b| b.weight = with_weights([f32::NAN, 0.5, 1.0]), BatchError::NonFinite { column: "weight", row: 0 });
}

#[test]
fn stop_rules_follow_the_paper() {
    let learner = LearnerSection {
        episode_budget: 10,
        stop_mean_return: 5.0,
        stop_window_episodes: 3,
        updates_max: 100,
        ..LearnerSection::default()
    };
    let mut window = StopWindow::new(3);
    assert_eq!(stop_rule(&learner, 0, &window, 0), None);
    // A high mean counts only once the window is full.
    window.push(10.0, 0.5);
    window.push(10.0, 0.5);
    assert_eq!(stop_rule(&learner, 2, &window, 0), None);
    window.push(10.0, 0.5);
    assert_eq!(stop_rule(&learner, 3, &window, 0), Some(StopReason::MeanReturn));
    // The window moves: old high returns drop out.
    for _ in 0..3 {
        window.push(0.0, 0.5);
    }
    assert_eq!(window.len(), 3);
    assert_eq!(stop_rule(&learner, 6, &window, 0), None);
    assert_eq!(stop_rule(&learner, 10, &window, 0), Some(StopReason::EpisodeBudget));
    assert_eq!(stop_rule(&learner, 6, &window, 100), Some(StopReason::UpdatesMax));
}
