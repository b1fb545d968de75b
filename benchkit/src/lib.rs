//! Helpers shared by the workspace's benches (`harness = false` binaries that print
//! `BENCH <name> <value>` lines): the calling thread's CPU time, the median of repetitions, the
//! line itself, and [`wander`], a scripted driver for the simulated robot.
//!
//! A dev-dependency only; std and libc, nothing else, so that any crate's benches can use it.

use std::fmt::Display;

/// CPU time of the calling thread, seconds (`CLOCK_THREAD_CPUTIME_ID`): a rate per CPU-second
/// does not suffer from other processes sharing the machine (print wall time beside it).
pub fn thread_cpu_s() -> f64 {
    let mut t = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: clock_gettime writes into the timespec we own.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut t) };
    t.tv_sec as f64 + t.tv_nsec as f64 * 1e-9
}

/// The median of `values` (the upper one of an even count). Panics when empty.
pub fn median(mut values: Vec<f64>) -> f64 {
    values.sort_by(f64::total_cmp);
    values[values.len() / 2]
}

/// Prints one `BENCH <name> <value>` line, the form the bench readers parse.
pub fn print(name: impl Display, value: impl Display) {
    println!("BENCH {name} {value}");
}

/// `value` with `decimals` digits after the point, for [`print`].
pub fn fixed(value: f64, decimals: usize) -> String {
    format!("{value:.decimals$}")
}

/// A cheap deterministic wanderer over laser ranges (right half first, normalised to [0, 1]):
/// forward at 0.4 m/s, turning away from the nearer side, on the spot when the 6 front beams
/// see under 0.15, with a jitter fixed by `tick`. Returns `(v, w)` in m/s and rad/s.
pub fn wander(obs: &[f32], tick: u64) -> [f32; 2] {
    let half = obs.len() / 2;
    let right: f32 = obs[..half].iter().sum();
    let left: f32 = obs[half..].iter().sum();
    let front = obs[half - 3..half + 3].iter().copied().fold(1.0, f32::min);
    let jitter = ((tick.wrapping_mul(2654435761) >> 7) % 100) as f32 / 100.0 - 0.5;
    let w = if left > right { 0.4 } else { -0.4 };
    if front < 0.15 {
        [0.0, w]
    } else {
        [0.4, 0.3 * w * (1.0 - front) + 0.2 * jitter]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_takes_the_middle_value() {
        assert_eq!(median(vec![3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(vec![4.0, 1.0, 3.0, 2.0]), 3.0);
    }

    #[test]
    fn fixed_rounds_to_the_digits() {
        assert_eq!(fixed(2.345, 1), "2.3");
        assert_eq!(fixed(1234.5678, 0), "1235");
    }

    #[test]
    fn thread_cpu_time_advances_with_work() {
        let start = thread_cpu_s();
        let mut x = 0u64;
        for i in 0..5_000_000u64 {
            x = std::hint::black_box(x.wrapping_add(i));
        }
        assert!(thread_cpu_s() > start);
    }

    #[test]
    fn wander_turns_on_the_spot_before_an_obstacle() {
        let mut obs = vec![1.0f32; 50];
        obs[24] = 0.1;
        assert_eq!(wander(&obs, 0)[0], 0.0);
        assert_eq!(wander(&[1.0f32; 50], 0)[0], 0.4);
    }
}
