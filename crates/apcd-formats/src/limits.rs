//! The largest counts a user may ask for, in one place for the command line and the Python
//! bindings: each is checked before anything is allocated or started, and a count beyond
//! its limit is one line naming the option, the value and the limit (instead of an abort
//! when the allocation fails, a `capacity overflow` panic, or hours of computation).
//!
//! Each check takes the name the user wrote (`"--particles"` on the command line,
//! `"particles"` in Python) so that the message names it.

/// Particles per replica of the bootstrap particle filter (`--particles`,
/// docs/derivation.md §8.4): each particle holds its state and its state-action vector on
/// the heap, about 200–300 bytes at the examples' sizes, so a million particles take a few
/// hundred MB per step, and every step of every replica costs a million emission densities;
/// the estimate's Monte Carlo error is far below its use long before that.
pub const MAX_PARTICLES: usize = 1_000_000;

/// Independent replicas of the particle filter (`--replicas`, docs/derivation.md §8.4): the
/// standard error shrinks as `1/√R`, so ten thousand replicas already give it to 1 % of one
/// replica's spread; each replica is a full particle filter run.
pub const MAX_REPLICAS: usize = 10_000;

/// Worker threads at most, whatever the machine (`--threads`): beyond a few hundred the
/// threads' stacks and the scheduling cost only slow the computation down.
pub const MAX_THREADS: usize = 256;

/// Worker threads per available core at most (`--threads`): the computations are CPU-bound,
/// so threads beyond the cores share them and only add overhead (1000 threads on 2 cores
/// ran 6× slower than 2).
pub const MAX_THREADS_PER_CORE: usize = 4;

/// The most memory the experiments of a sweep may take (8 GiB): their noise, the teacher's
/// rollout and figure data, and one working rollout per thread (the experiment crate's
/// `SweepConfig::check` and `ArmConfig::check` turn it into a number of experiments).
pub const MAX_EXPERIMENT_BYTES: u64 = 8 << 30;

/// The most memory a result built whole in memory may take (8 GiB): a count of runs (or
/// of anything else) whose arrays are returned at once, not written in blocks as
/// `apcd rollout` writes them, is refused beyond it ([`check_in_memory`]) instead of
/// aborting when the allocation fails.
pub const MAX_IN_MEMORY_BYTES: u64 = 8 << 30;

/// A count beyond its limit, or below its minimum.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{name} {value}: {message}")]
pub struct CountError {
    /// The option as the user wrote it (`"--particles"`, `"particles"`).
    pub name: String,
    /// The value given.
    pub value: i128,
    /// What is wrong, naming the limit.
    pub message: String,
}

/// Checks `min <= value <= max` for the count `name`; `what` says what one unit is for the
/// message (`"particles per replica"`).
///
/// # Errors
/// [`CountError`] naming `name`, the value and the bound it violates.
pub fn check_count(
    name: &str,
    value: i128,
    min: usize,
    max: usize,
    what: &str,
) -> Result<usize, CountError> {
    let err = |message: String| CountError {
        name: name.to_string(),
        value,
        message,
    };
    if value < min as i128 {
        // Negative counts come here too (the command line parses them as numbers).
        return Err(err(format!("must be at least {min}")));
    }
    if value > max as i128 {
        return Err(err(format!("at most {max} {what} are allowed")));
    }
    Ok(value as usize)
}

/// Particles per replica: `1..=`[`MAX_PARTICLES`].
///
/// # Errors
/// [`CountError`] naming `name` and the limit.
pub fn check_particles(name: &str, value: i128) -> Result<usize, CountError> {
    check_count(name, value, 1, MAX_PARTICLES, "particles per replica")
}

/// Replicas of the particle filter: `2..=`[`MAX_REPLICAS`] (the standard error needs two).
///
/// # Errors
/// [`CountError`] naming `name` and the limit.
pub fn check_replicas(name: &str, value: i128) -> Result<usize, CountError> {
    if value < 2 {
        return Err(CountError {
            name: name.to_string(),
            value,
            message: "must be at least 2 (the standard error needs two)".into(),
        });
    }
    check_count(name, value, 2, MAX_REPLICAS, "replicas")
}

/// Checks a count of at least 1 whose result is held in memory whole, `bytes_each` bytes
/// per unit (for example runs of `T + 1` steps of `n + m + p` float64 values:
/// `8 (T + 1)(n + m + p)`): at most [`MAX_IN_MEMORY_BYTES`] in all. `what` names a unit
/// in the plural (`"runs"`).
///
/// # Errors
/// [`CountError`] naming `name`, the value, the memory it would take and the most that
/// fit.
pub fn check_in_memory(
    name: &str,
    value: i128,
    bytes_each: u64,
    what: &str,
) -> Result<usize, CountError> {
    let most = MAX_IN_MEMORY_BYTES / bytes_each.max(1);
    let count = check_count(name, value, 1, usize::MAX, what)?;
    if count as u128 * bytes_each as u128 > MAX_IN_MEMORY_BYTES as u128 {
        return Err(CountError {
            name: name.to_string(),
            value,
            message: format!(
                "{what} of {bytes_each} bytes each would need {:.1} GiB of memory; at most {most} fit in {} GiB",
                count as f64 * bytes_each as f64 / (1u64 << 30) as f64,
                MAX_IN_MEMORY_BYTES >> 30
            ),
        });
    }
    Ok(count)
}

/// The cores available to this process (1 if unknown).
pub fn available_cores() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// The most worker threads allowed on this machine:
/// `min(`[`MAX_THREADS`]`, `[`MAX_THREADS_PER_CORE`]` × cores)`.
pub fn thread_limit() -> usize {
    MAX_THREADS.min(MAX_THREADS_PER_CORE.saturating_mul(available_cores()))
}

/// Checks a number of worker threads: at least 1 and at most [`thread_limit`]. Returns a
/// warning (one line, without a prefix) when the count is above the available cores (the
/// extra threads share them).
///
/// # Errors
/// [`CountError`] naming `name`, the limit and the cores.
pub fn check_threads(name: &str, value: i128) -> Result<Option<String>, CountError> {
    let cores = available_cores();
    let limit = thread_limit();
    if value < 1 {
        return Err(CountError {
            name: name.to_string(),
            value,
            message: "must be at least 1".into(),
        });
    }
    if value > limit as i128 {
        return Err(CountError {
            name: name.to_string(),
            value,
            message: format!(
                "at most {limit} worker threads are allowed on this machine ({cores} core{}; the limit is {MAX_THREADS_PER_CORE} per core, and never more than {MAX_THREADS})",
                if cores == 1 { "" } else { "s" }
            ),
        });
    }
    Ok((value > cores as i128).then(|| {
        format!(
            "{name} {value} is more than the {cores} available core{}: the extra threads share them and make the run slower, not faster",
            if cores == 1 { "" } else { "s" }
        )
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_beyond_their_limits_name_the_option_and_the_limit() {
        let e = check_particles("--particles", 100_000_000_000).unwrap_err();
        assert_eq!(
            e.to_string(),
            "--particles 100000000000: at most 1000000 particles per replica are allowed"
        );
        assert_eq!(
            check_particles("particles", u64::MAX as i128)
                .unwrap_err()
                .name,
            "particles"
        );
        assert_eq!(
            check_particles("p", MAX_PARTICLES as i128),
            Ok(MAX_PARTICLES)
        );
        assert!(check_particles("p", 0).is_err());
        assert!(check_replicas("r", 1)
            .unwrap_err()
            .message
            .contains("at least 2"));
        assert!(check_replicas("r", MAX_REPLICAS as i128 + 1).is_err());
        assert_eq!(check_replicas("r", 2), Ok(2));
    }

    #[test]
    fn results_held_in_memory_are_bounded_by_their_bytes() {
        let per_run = 8 * 51 * 8; // 51 steps of 8 float64 values
        assert_eq!(check_in_memory("runs", 1000, per_run, "runs"), Ok(1000));
        let e = check_in_memory("runs", 1_000_000_000_000, per_run, "runs").unwrap_err();
        assert!(
            e.to_string()
                .starts_with("runs 1000000000000: runs of 3264 bytes each would need")
                && e.message
                    .contains(&format!("at most {} fit in 8 GiB", (8u64 << 30) / per_run)),
            "{e}"
        );
        assert!(check_in_memory("runs", 0, per_run, "runs").is_err());
        assert!(check_in_memory("runs", -5, per_run, "runs").is_err());
    }

    #[test]
    fn threads_are_bounded_relative_to_the_cores() {
        let cores = available_cores();
        let limit = thread_limit();
        assert!(limit <= MAX_THREADS && limit <= MAX_THREADS_PER_CORE * cores);
        assert!(check_threads("--threads", 0).is_err());
        assert!(check_threads("--threads", -2).is_err());
        assert!(check_threads("--threads", limit as i128 + 1)
            .unwrap_err()
            .message
            .contains(&format!("at most {limit}")));
        assert_eq!(check_threads("--threads", 1), Ok(None));
        assert_eq!(check_threads("--threads", cores as i128), Ok(None));
        if cores < limit {
            let w = check_threads("--threads", cores as i128 + 1)
                .unwrap()
                .unwrap();
            assert!(w.contains("available core"), "{w}");
        }
    }
}
