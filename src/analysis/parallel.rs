//! A small work queue on scoped threads: jobs that may queue further jobs, run by a fixed
//! number of workers, their messages collected on the calling thread.
//!
//! Reference: the classic bounded-worker job queue (a `Mutex<VecDeque>` and a `Condvar`)
//! over `std::thread::scope`; no external scheduler, so no thread outlives the call and the
//! jobs may borrow the caller's data.
//!
//! Contract of [`run_jobs`]: jobs are taken in queue order; every job, including those that
//! running jobs queue (at the back), runs exactly once unless the run is stopped. With one
//! worker everything runs on the calling thread. The calling thread hands each message
//! to `collect` as it arrives, and calls `idle` whenever it has waited [`IDLE_POLL`] for one
//! (with one worker, between jobs); the first `Err` of either sets the cancel flag (long jobs poll it via
//! [`Queue::cancel_flag`] and return early), no further job starts, and that error is
//! returned once the running jobs have returned. A worker waits while the queue is empty
//! but a running job may still queue more, and ends when none can.
//!
//! Complexity: O(1) per job under one lock, plus one channel message per result; `workers`
//! threads for the duration of the call.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Condvar, Mutex, mpsc};
use std::time::Duration;

/// How long the calling thread waits for a message before it calls `idle`: the caller's
/// own stop signal is seen this soon, and the running jobs stop at their next poll of the
/// cancel flag.
pub(crate) const IDLE_POLL: Duration = Duration::from_millis(50);

/// The queue the jobs see: they can queue more jobs and watch the cancel flag.
pub(crate) struct Queue<J> {
    state: Mutex<State<J>>,
    ready: Condvar,
    cancel: AtomicBool,
}

struct State<J> {
    jobs: VecDeque<J>,
    /// Jobs taken and not yet finished; they may still queue more.
    running: usize,
}

impl<J> Queue<J> {
    fn new(jobs: impl IntoIterator<Item = J>) -> Self {
        Self {
            state: Mutex::new(State {
                jobs: jobs.into_iter().collect(),
                running: 0,
            }),
            ready: Condvar::new(),
            cancel: AtomicBool::new(false),
        }
    }

    /// Appends `jobs` at the back of the queue.
    pub(crate) fn push(&self, jobs: impl IntoIterator<Item = J>) {
        if let Ok(mut s) = self.state.lock() {
            s.jobs.extend(jobs);
        }
        self.ready.notify_all();
    }

    /// Set when the run is stopped; a long job checks it and returns early.
    pub(crate) fn cancel_flag(&self) -> &AtomicBool {
        &self.cancel
    }

    /// The next job, waiting while a running job may still queue some; `None` when all is
    /// done or the run is stopped.
    fn take(&self) -> Option<J> {
        // A poisoned lock means a job panicked (a bug); stop taking jobs.
        let mut s = self.state.lock().ok()?;
        loop {
            if self.cancel.load(Ordering::Relaxed) {
                return None;
            }
            if let Some(job) = s.jobs.pop_front() {
                s.running += 1;
                return Some(job);
            }
            if s.running == 0 {
                return None;
            }
            s = self.ready.wait(s).ok()?;
        }
    }

    /// Marks a taken job finished (after it queued what it queues).
    fn finished(&self) {
        if let Ok(mut s) = self.state.lock() {
            s.running -= 1;
        }
        self.ready.notify_all();
    }

    fn stop(&self) {
        self.cancel.store(true, Ordering::Relaxed);
        let _guard = self.state.lock();
        self.ready.notify_all();
    }
}

/// Runs `jobs`, and every job they queue, on `workers` threads (the calling thread when
/// `workers <= 1`). `run(job, queue)` does one job and returns its messages; `collect`
/// receives them on the calling thread, and `idle` is called there while it waits. See the
/// module doc for the stopping rule.
pub(crate) fn run_jobs<J, M, E>(
    jobs: impl IntoIterator<Item = J>,
    workers: usize,
    run: impl Fn(J, &Queue<J>) -> Vec<M> + Sync,
    mut collect: impl FnMut(M) -> Result<(), E>,
    mut idle: impl FnMut() -> Result<(), E>,
) -> Result<(), E>
where
    J: Send,
    M: Send,
{
    let queue = Queue::new(jobs);
    if workers <= 1 {
        while let Some(job) = queue.take() {
            if let Err(e) = idle() {
                queue.stop();
                return Err(e);
            }
            let msgs = run(job, &queue);
            queue.finished();
            for msg in msgs {
                if let Err(e) = collect(msg) {
                    queue.stop();
                    return Err(e);
                }
            }
        }
        return Ok(());
    }
    let mut outcome = Ok(());
    std::thread::scope(|s| {
        let (tx, rx) = mpsc::channel::<M>();
        for _ in 0..workers {
            let tx = tx.clone();
            let (queue, run) = (&queue, &run);
            s.spawn(move || {
                while let Some(job) = queue.take() {
                    let msgs = run(job, queue);
                    queue.finished();
                    for msg in msgs {
                        // The receiver only goes away once the run is stopped.
                        let _ = tx.send(msg);
                    }
                }
            });
        }
        drop(tx);
        loop {
            let step = match rx.recv_timeout(IDLE_POLL) {
                Ok(msg) => collect(msg),
                Err(mpsc::RecvTimeoutError::Timeout) => idle(),
                Err(mpsc::RecvTimeoutError::Disconnected) => break,
            };
            if let Err(e) = step {
                outcome = Err(e);
                queue.stop();
                break;
            }
        }
    });
    outcome
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Job `n > 0` queues `n - 1` twice; every job reports its number.
    fn tree(workers: usize) -> Vec<u32> {
        let mut seen = Vec::new();
        let r: Result<(), ()> = run_jobs(
            [3u32],
            workers,
            |n, q| {
                if n > 0 {
                    q.push([n - 1, n - 1]);
                }
                vec![n]
            },
            |n| {
                seen.push(n);
                Ok(())
            },
            || Ok(()),
        );
        assert!(r.is_ok());
        seen.sort_unstable();
        seen
    }

    #[test]
    fn every_queued_job_runs_once() {
        let want = vec![0, 0, 0, 0, 0, 0, 0, 0, 1, 1, 1, 1, 2, 2, 3];
        assert_eq!(tree(1), want);
        assert_eq!(tree(2), want);
    }

    #[test]
    fn the_first_collect_error_stops_the_run() {
        for workers in [1, 2] {
            let mut got = 0;
            let r = run_jobs(
                0..1000u32,
                workers,
                |n, _| vec![n],
                |_| {
                    got += 1;
                    if got == 3 { Err("stop") } else { Ok(()) }
                },
                || Ok(()),
            );
            assert_eq!(r, Err("stop"));
            assert_eq!(got, 3, "{workers} workers");
        }
    }

    #[test]
    fn stopping_sets_the_cancel_flag_for_running_jobs() {
        let r = run_jobs(
            [0u32, 1],
            2,
            |n, q| {
                if n == 1 {
                    // Waits for the collector to stop the run.
                    while !q.cancel_flag().load(Ordering::Relaxed) {
                        std::thread::yield_now();
                    }
                }
                vec![n]
            },
            |n| if n == 0 { Err(n) } else { Ok(()) },
            || Ok(()),
        );
        assert_eq!(r, Err(0));
    }

    #[test]
    fn an_idle_error_stops_jobs_that_never_report() {
        for workers in [1, 2] {
            let mut idles = 0;
            let r: Result<(), &str> = run_jobs(
                [0u32, 1, 2],
                workers,
                |_, q| {
                    // Runs until the run is stopped, as a long job polling the flag does.
                    while workers > 1 && !q.cancel_flag().load(Ordering::Relaxed) {
                        std::thread::yield_now();
                    }
                    Vec::<u32>::new()
                },
                |_| Ok(()),
                || {
                    idles += 1;
                    if idles == 2 {
                        Err("interrupted")
                    } else {
                        Ok(())
                    }
                },
            );
            assert_eq!(r, Err("interrupted"), "{workers} workers");
            assert_eq!(idles, 2);
        }
    }
}
