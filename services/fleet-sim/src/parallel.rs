//! The simulator's one way to spread independent runs over the cores.

/// `run(0) .. run(count - 1)` on `threads` threads (clamped to 1..=64), in index order.
/// Indices are dealt out round-robin, so neighbouring indices (which often cost about
/// the same) land on different threads. A panic in `run` is raised again here rather
/// than losing that thread's results.
pub fn map_indexed<T: Send>(
    count: usize,
    threads: usize,
    run: impl Fn(usize) -> T + Sync,
) -> Vec<T> {
    let threads = threads.clamp(1, 64);
    let run = &run;
    let mut results: Vec<(usize, T)> = std::thread::scope(|scope| {
        let workers: Vec<_> = (0..threads)
            .map(|worker| {
                scope.spawn(move || {
                    (worker..count)
                        .step_by(threads)
                        .map(|i| (i, run(i)))
                        .collect::<Vec<_>>()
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
    }
}
