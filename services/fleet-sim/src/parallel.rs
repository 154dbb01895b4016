//! The simulator's one way to spread independent runs over the cores.

use std::sync::atomic::{AtomicUsize, Ordering};

/// Indices a worker takes at a time: small enough that the last chunks even out the
/// threads, large enough that taking one costs nothing beside the runs.
const CHUNK: usize = 16;

/// `run(0) .. run(count - 1)` on `threads` threads (clamped to 1..=64), in index order.
/// Each free thread takes the next chunk of indices, so threads whose runs happen to be
/// cheaper take more of them: dealt out in a fixed pattern instead, the study's four
/// cases (a crossing's case is its index modulo four) would put the two longest on one
/// of two threads, which would then run well after the other. Results do not depend on
/// the split: each index is run on its own. A panic in `run` is raised again here rather
/// than losing that thread's results.
pub fn map_indexed<T: Send>(
    count: usize,
    threads: usize,
    run: impl Fn(usize) -> T + Sync,
) -> Vec<T> {
    let threads = threads.clamp(1, 64);
    let run = &run;
    let next = &AtomicUsize::new(0);
    let mut results: Vec<(usize, T)> = std::thread::scope(|scope| {
        let workers: Vec<_> = (0..threads)
            .map(|_| {
                scope.spawn(move || {
                    let mut done = Vec::new();
                    loop {
                        let start = next.fetch_add(CHUNK, Ordering::Relaxed);
                        if start >= count {
                            return done;
                        }
                        done.extend((start..(start + CHUNK).min(count)).map(|i| (i, run(i))));
                    }
                })
            })
            .collect();
        workers
            .into_iter()
            .flat_map(|w| {
                w.join()
                    .unwrap_or_else(|panic| std::panic::resume_unwind(panic))
            })
            .collect()
    });
    results.sort_by_key(|(i, _)| *i);
    results.into_iter().map(|(_, r)| r).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn results_come_back_in_index_order_whatever_the_threads() {
        for threads in [0, 1, 2, 7, 100] {
            assert_eq!(
                map_indexed(10, threads, |i| i * i),
                (0..10).map(|i| i * i).collect::<Vec<_>>()
            );
        }
        assert!(map_indexed(0, 4, |i| i).is_empty());
        // Past a chunk's end, and a count no chunk divides.
        assert_eq!(map_indexed(1_001, 3, |i| i), (0..1_001).collect::<Vec<_>>());
    }
}
