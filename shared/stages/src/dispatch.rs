//! The job dispatcher of stage 2 as a state machine: it hears heartbeats, completions and the
//! clock, and answers with assignments and failures. It holds no transport, so it is tested
//! on its own; the classifier process feeds it from the bus.
//!
//! Rules:
//! - Only the run's workers take part ([`Members`]): the ids the launcher starts and those a
//!   bridge serves. A heartbeat of another id, or a local id claiming another host (or a
//!   remote id claiming none, or a pid no process can have), is refused; so is a completion
//!   of a job the dispatcher never gave that worker.
//! - A worker joins with its first heartbeat and is live while its process exists and it was
//!   heard from within `timeout` (a worker on another host, its heartbeats forwarded by
//!   `posepipe-bridge`: while heard from within `timeout`). A worker that says it is leaving gets nothing more.
//! - A job goes to exactly one worker: the live, non-leaving worker with the fewest
//!   unfinished jobs (ties: lowest id), while it has fewer than `max_per_worker`.
//! - A worker that is gone (dead process, silent past the timeout, or a new process under the
//!   same id: another pid or host) has its unfinished jobs sent once more (attempt 2) to another worker; a job
//!   whose second worker is gone too is failed, with the reason.
//! - A job its worker is done with but whose completion has not come for `timeout` is sent
//!   once more the same way: the worker's heartbeat counted it finished (jobs reach a worker
//!   and are worked in the order given), or the worker sat idle with it outstanding. Its
//!   message or its result was lost on the way (a link that dropped it, a full queue).
//! - A completion retires its job wherever it is (a retried job whose first worker answered
//!   after all is done, and its queued retry is dropped).
//! - With no live worker (none joined, or all gone or leaving) for `timeout`, the waiting jobs
//!   fail with that reason, and so does each new job while none is live: the run goes on and
//!   ends, every object accounted.

use std::collections::{BTreeMap, BTreeSet, HashMap, VecDeque};

use posepipe_ipc::msg::{Heartbeat, JobHeader, JobStatus, PoseResult};

/// Times a job is sent at most.
pub const MAX_ATTEMPTS: u32 = 2;

struct Worker {
    pid: u32,
    /// `Heartbeat::remote_host` (0: this host).
    host: u64,
    last_ns: u64,
    leaving: bool,
    outstanding: Vec<u64>,
    /// Jobs given to this process so far: a job's ordinal, to match the heartbeat's count of
    /// jobs finished.
    given: u64,
}

struct Job {
    header: JobHeader,
    points: Vec<f32>,
    worker: Option<u32>,
    /// Every worker it was sent to (one per attempt): whose completion retires it.
    given: Vec<u32>,
    /// Its place among the jobs given to its present worker (1: the first).
    ordinal: u64,
    /// Since when its worker's heartbeats say it is done with it (finished or idle beside it).
    unanswered_since_ns: Option<u64>,
}

/// The workers of a run: ids `0..local` on this host (the launcher starts them), and the
/// ids a bridge serves from other hosts.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Members {
    pub local: u32,
    pub remote: BTreeSet<u32>,
}

impl Members {
    /// Why `hb` is not a heartbeat of one of these workers, if it is not.
    fn refuses(&self, hb: &Heartbeat) -> Option<&'static str> {
        if hb.worker < self.local {
            if hb.remote_host != 0 {
                return Some("a local worker's id from another host");
            }
            // kill(2) takes an i32: a larger pid would name a process group.
            if hb.pid > i32::MAX as u32 {
                return Some("a pid no process has");
            }
            None
        } else if self.remote.contains(&hb.worker) {
            (hb.remote_host == 0).then_some("a remote worker's id from this host")
        } else {
            Some("a worker id this run does not have")
        }
    }
}

/// A job to send now.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Assignment {
    pub worker: u32,
    pub header: JobHeader,
}

pub struct Dispatcher {
    members: Members,
    workers: BTreeMap<u32, Worker>,
    jobs: HashMap<u64, Job>,
    pending: VecDeque<u64>,
    next_job: u64,
    timeout_ns: u64,
    max_per_worker: usize,
    /// Last time a worker able to take jobs was known (ns; the first tick, before any).
    last_live_ns: Option<u64>,
}

impl Dispatcher {
    pub fn new(members: Members, timeout_ns: u64, max_per_worker: usize) -> Dispatcher {
        Dispatcher {
            members,
            workers: BTreeMap::new(),
            jobs: HashMap::new(),
            pending: VecDeque::new(),
            next_job: 1,
            timeout_ns,
            max_per_worker: max_per_worker.max(1),
            last_live_ns: None,
        }
    }

    /// Queues a job; its id and first attempt are set here. Returns the id.
    pub fn submit(&mut self, mut header: JobHeader, points: Vec<f32>) -> u64 {
        let id = self.next_job;
        self.next_job += 1;
        header.job_id = id;
        header.attempt = 1;
        self.jobs.insert(
            id,
            Job {
                header,
                points,
                worker: None,
                given: Vec::new(),
                ordinal: 0,
                unanswered_since_ns: None,
            },
        );
        self.pending.push_back(id);
        id
    }

    /// A worker's heartbeat, heard at `now_ns`. Returns the jobs that failed because the
    /// worker restarted under its id with their second attempt on it; refuses (with the
    /// reason) a heartbeat that is not of one of the run's [`Members`].
    pub fn heartbeat(
        &mut self,
        hb: &Heartbeat,
        now_ns: u64,
    ) -> Result<Vec<PoseResult>, &'static str> {
        if let Some(why) = self.members.refuses(hb) {
            return Err(why);
        }
        let w = self.workers.entry(hb.worker).or_insert_with(|| {
            tracing::info!("worker {} (pid {}) joined", hb.worker, hb.pid);
            Worker {
                pid: hb.pid,
                host: hb.remote_host,
                last_ns: now_ns,
                leaving: false,
                outstanding: Vec::new(),
                given: 0,
            }
        });
        let mut failed = Vec::new();
        if (w.pid, w.host) != (hb.pid, hb.remote_host) {
            tracing::info!(
                "worker {} restarted (pid {} -> {}, host {:x} -> {:x})",
                hb.worker,
                w.pid,
                hb.pid,
                w.host,
                hb.remote_host
            );
            let lost = std::mem::take(&mut w.outstanding);
            (w.pid, w.host, w.given) = (hb.pid, hb.remote_host, 0);
            self.requeue(lost, hb.worker, "gone", &mut failed);
        }
        let w = self.workers.get_mut(&hb.worker).expect("inserted above");
        w.last_ns = now_ns;
        w.leaving = hb.leaving != 0;
        if !w.leaving {
            self.last_live_ns = Some(now_ns);
        }
        let lost = self.unanswered(hb, now_ns);
        self.requeue(lost, hb.worker, "done with it, no answer came", &mut failed);
        Ok(failed)
    }

    /// Takes from `hb`'s worker the jobs it has been done with for `timeout` with no
    /// completion come: its count of finished jobs passed them, or it was idle beside them.
    fn unanswered(&mut self, hb: &Heartbeat, now_ns: u64) -> Vec<u64> {
        let Some(w) = self.workers.get_mut(&hb.worker) else {
            return Vec::new();
        };
        let (jobs, timeout_ns) = (&mut self.jobs, self.timeout_ns);
        let mut lost = Vec::new();
        w.outstanding.retain(|id| {
            let Some(job) = jobs.get_mut(id) else {
                return false;
            };
            if job.ordinal > hb.done && hb.busy != 0 {
                job.unanswered_since_ns = None; // still queued behind the job it works on
                return true;
            }
            let since = *job.unanswered_since_ns.get_or_insert(now_ns);
            let keep = now_ns.saturating_sub(since) <= timeout_ns;
            if !keep {
                lost.push(*id);
            }
            keep
        });
        lost
    }

    /// `worker` finished `job_id` (found, not found or failed: its result went forward).
    /// Refused when the job is open and was never given to `worker`; a job finished or
    /// failed already is left as it is.
    pub fn done(&mut self, job_id: u64, worker: u32) -> Result<(), &'static str> {
        let Some(job) = self.jobs.get(&job_id) else {
            return Ok(());
        };
        if !job.given.contains(&worker) {
            return Err("a completion of a job not given to that worker");
        }
        let job = self.jobs.remove(&job_id).expect("present");
        if let Some(w) = job.worker.and_then(|w| self.workers.get_mut(&w)) {
            w.outstanding.retain(|j| *j != job_id);
        }
        Ok(())
    }

    /// Drops the workers that are gone at `now_ns` (`alive(pid)` tells whether a process of
    /// this host exists) and requeues their jobs; returns the jobs that failed for good.
    pub fn tick(&mut self, now_ns: u64, alive: impl Fn(u32) -> bool) -> Vec<PoseResult> {
        let dead: Vec<u32> = self
            .workers
            .iter()
            .filter(|(_, w)| {
                (w.host == 0 && !alive(w.pid)) || now_ns.saturating_sub(w.last_ns) > self.timeout_ns
            })
            .map(|(id, _)| *id)
            .collect();
        let mut failed = Vec::new();
        for id in dead {
            let w = self.workers.remove(&id).expect("listed");
            tracing::warn!(
                "worker {id} (pid {}) is gone; {} unfinished jobs",
                w.pid,
                w.outstanding.len()
            );
            self.requeue(w.outstanding, id, "gone", &mut failed);
        }
        if self.workers.values().any(|w| !w.leaving) {
            self.last_live_ns = Some(now_ns);
        }
        let since = *self.last_live_ns.get_or_insert(now_ns);
        if now_ns.saturating_sub(since) > self.timeout_ns {
            let waiting: Vec<u64> = self.pending.drain(..).collect();
            for job_id in waiting {
                let Some(job) = self.jobs.remove(&job_id) else {
                    continue;
                };
                let mut r = PoseResult {
                    status: JobStatus::Failed as u32,
                    ..PoseResult::for_job(&job.header, 0)
                };
                r.set_reason(&format!(
                    "no live worker for {} ms",
                    self.timeout_ns / 1_000_000
                ));
                failed.push(r);
            }
        }
        failed
    }

    /// The next job to send and its worker, if a job waits and a worker has room; the job
    /// counts as the worker's from now on.
    pub fn next_assignment(&mut self) -> Option<Assignment> {
        loop {
            let &job_id = self.pending.front()?;
            if !self.jobs.contains_key(&job_id) {
                self.pending.pop_front(); // done already (a late answer to a retried job)
                continue;
            }
            let (&wid, _) = self
                .workers
                .iter()
                .filter(|(_, w)| !w.leaving && w.outstanding.len() < self.max_per_worker)
                .min_by_key(|(id, w)| (w.outstanding.len(), **id))?;
            self.pending.pop_front();
            let job = self.jobs.get_mut(&job_id).expect("checked");
            let w = self.workers.get_mut(&wid).expect("chosen");
            w.given += 1;
            w.outstanding.push(job_id);
            job.worker = Some(wid);
            job.given.push(wid);
            job.ordinal = w.given;
            job.unanswered_since_ns = None;
            return Some(Assignment {
                worker: wid,
                header: job.header,
            });
        }
    }

    /// The scene points of a job not yet finished.
    pub fn points(&self, job_id: u64) -> &[f32] {
        self.jobs.get(&job_id).map_or(&[], |j| &j.points)
    }

    /// Jobs wait for workers faster than they are taken: stop reading frames for now.
    pub fn backlogged(&self) -> bool {
        self.pending.len() > 4 * self.workers.len().max(1)
    }

    /// Jobs waiting for a worker with room.
    pub fn waiting(&self) -> usize {
        self.pending
            .iter()
            .filter(|id| self.jobs.contains_key(id))
            .count()
    }

    /// Jobs submitted and not finished or failed.
    pub fn unfinished(&self) -> usize {
        self.jobs.len()
    }

    pub fn workers(&self) -> usize {
        self.workers.len()
    }

    /// Sends `worker`'s `lost` jobs once more, or fails those on their last attempt; `why`
    /// says what became of them.
    fn requeue(&mut self, lost: Vec<u64>, worker: u32, why: &str, failed: &mut Vec<PoseResult>) {
        for job_id in lost {
            let Some(job) = self.jobs.get_mut(&job_id) else {
                continue;
            };
            if job.header.attempt < MAX_ATTEMPTS {
                job.header.attempt += 1;
                job.worker = None;
                self.pending.push_front(job_id);
                tracing::info!("job {job_id} of worker {worker} ({why}): retrying");
            } else {
                let job = self.jobs.remove(&job_id).expect("present");
                let h = job.header;
                let mut r = PoseResult {
                    status: JobStatus::Failed as u32,
                    ..PoseResult::for_job(&h, worker)
                };
                r.set_reason(&format!(
                    "worker {worker} {why} on attempt {} of {MAX_ATTEMPTS}",
                    h.attempt
                ));
                failed.push(r);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: u64 = 1_000_000_000;

    fn members() -> Members {
        Members {
            local: 2,
            remote: [7].into(),
        }
    }

    fn hb(worker: u32, pid: u32) -> Heartbeat {
        Heartbeat {
            worker,
            pid,
            ..Default::default()
        }
    }

    fn job(d: &mut Dispatcher, seq: u64) -> u64 {
        d.submit(
            JobHeader {
                seq,
                ..Default::default()
            },
            vec![seq as f32; 3],
        )
    }

    #[test]
    fn least_loaded_worker_with_room_gets_the_job() {
        let mut d = Dispatcher::new(members(), 5 * S, 2);
        assert_eq!(job(&mut d, 0), 1);
        assert!(d.next_assignment().is_none(), "no worker yet");
        d.heartbeat(&hb(1, 11), 0).unwrap();
        d.heartbeat(&hb(0, 10), 0).unwrap();
        for seq in 1..5 {
            job(&mut d, seq);
        }
        let got: Vec<(u32, u64)> = std::iter::from_fn(|| d.next_assignment())
            .map(|a| (a.worker, a.header.job_id))
            .collect();
        // Ties go to the lower id; each worker takes at most 2.
        assert_eq!(got, [(0, 1), (1, 2), (0, 3), (1, 4)]);
        assert_eq!(d.points(3), &[2.0; 3]);
        d.done(3, 0).unwrap();
        assert_eq!(
            d.next_assignment().map(|a| (a.worker, a.header.job_id)),
            Some((0, 5))
        );
        assert_eq!(d.unfinished(), 4);
    }

    #[test]
    fn a_silent_or_dead_worker_has_its_jobs_retried_once_then_failed() {
        let mut d = Dispatcher::new(members(), 5 * S, 4);
        d.heartbeat(&hb(0, 10), 0).unwrap();
        d.heartbeat(&hb(1, 11), 0).unwrap();
        let a = job(&mut d, 0);
        assert_eq!(d.next_assignment().unwrap().worker, 0);
        // Worker 0 goes silent; worker 1 keeps beating.
        d.heartbeat(&hb(1, 11), 4 * S).unwrap();
        assert!(d.tick(6 * S, |_| true).is_empty());
        assert_eq!(d.workers(), 1);
        let retry = d.next_assignment().unwrap();
        assert_eq!(
            (retry.worker, retry.header.job_id, retry.header.attempt),
            (1, a, 2)
        );
        // Worker 1's process dies: the second attempt fails, with the reason.
        let failed = d.tick(6 * S, |pid| pid != 11);
        assert_eq!(failed.len(), 1);
        assert_eq!(failed[0].job_id, a);
        assert_eq!(
            JobStatus::from_u32(failed[0].status),
            Some(JobStatus::Failed)
        );
        assert!(
            failed[0].reason().contains("attempt 2"),
            "{}",
            failed[0].reason()
        );
        assert_eq!(d.unfinished(), 0);
    }

    #[test]
    fn a_restart_under_the_same_id_requeues_and_a_late_answer_wins() {
        let mut d = Dispatcher::new(members(), 5 * S, 4);
        d.heartbeat(&hb(0, 10), 0).unwrap();
        let a = job(&mut d, 0);
        d.next_assignment().unwrap();
        assert!(
            d.heartbeat(&hb(0, 20), S).unwrap().is_empty(),
            "first loss: retried"
        );
        // The old process's answer arrives after all: the queued retry is dropped.
        d.done(a, 0).unwrap();
        assert!(d.next_assignment().is_none());
        assert_eq!(d.unfinished(), 0);
    }

    #[test]
    fn a_job_its_live_worker_is_done_with_but_never_answered_is_retried() {
        let beat = |worker, busy, done| Heartbeat {
            busy,
            done,
            ..hb(worker, 10 + worker)
        };
        let mut d = Dispatcher::new(members(), 5 * S, 4);
        d.heartbeat(&beat(0, 0, 0), 0).unwrap();
        d.heartbeat(&beat(1, 0, 0), 0).unwrap();
        let (a, b, c) = (job(&mut d, 0), job(&mut d, 1), job(&mut d, 2));
        for _ in 0..3 {
            d.next_assignment().unwrap();
        }
        // Worker 0 has a and c; it finished a (its result lost on the way) and works on c.
        // Worker 1 has b, lost before it came: worker 1 sits idle.
        for t in 1..=5 {
            d.heartbeat(&beat(0, 1, 1), t * S).unwrap();
            d.heartbeat(&beat(1, 0, 0), t * S).unwrap();
        }
        assert!(d.next_assignment().is_none(), "not yet: a result may lag");
        d.heartbeat(&beat(0, 1, 1), 6 * S + 1).unwrap();
        d.heartbeat(&beat(1, 0, 0), 6 * S + 1).unwrap();
        let retried: Vec<(u64, u32, u32)> = std::iter::from_fn(|| d.next_assignment())
            .map(|r| (r.header.job_id, r.worker, r.header.attempt))
            .collect();
        // b went to the front last, so it goes first (to the least loaded worker, its own: it
        // lives); c, queued behind a, stays where it is.
        assert_eq!(retried, [(b, 1, 2), (a, 0, 2)]);
        assert_eq!(d.unfinished(), 3);
        // The first answer to a comes after all: it retires the job, the retry's is ignored.
        d.done(a, 0).unwrap();
        assert_eq!(d.done(a, 1), Ok(()));
        // Worker 1 finishes b and again no answer comes: it fails, with the reason.
        d.heartbeat(&beat(1, 0, 1), 7 * S).unwrap();
        let failed = d.heartbeat(&beat(1, 0, 1), 13 * S).unwrap();
        assert_eq!(failed.len(), 1, "{failed:?}");
        assert_eq!(failed[0].job_id, b);
        assert!(
            failed[0].reason().contains("no answer"),
            "{}",
            failed[0].reason()
        );
        d.done(c, 0).unwrap();
        assert_eq!(d.unfinished(), 0);
    }

    #[test]
    fn with_no_live_worker_jobs_fail_after_the_timeout() {
        let mut d = Dispatcher::new(members(), 5 * S, 4);
        let a = job(&mut d, 0);
        assert!(d.tick(0, |_| true).is_empty());
        assert!(
            d.tick(4 * S, |_| true).is_empty(),
            "waits for a worker to join"
        );
        let failed = d.tick(6 * S, |_| true);
        assert_eq!(failed.iter().map(|r| r.job_id).collect::<Vec<_>>(), [a]);
        assert!(
            failed[0].reason().contains("no live worker"),
            "{}",
            failed[0].reason()
        );
        // A worker that joins and dies: its job is retried, then fails for want of workers.
        d.heartbeat(&hb(0, 10), 7 * S).unwrap();
        let b = job(&mut d, 1);
        d.next_assignment().unwrap();
        assert!(d.tick(8 * S, |pid| pid != 10).is_empty(), "retry queued");
        let failed = d.tick(14 * S, |_| true);
        assert_eq!(failed.iter().map(|r| r.job_id).collect::<Vec<_>>(), [b]);
        assert_eq!(d.unfinished(), 0);
    }

    #[test]
    fn a_leaving_worker_gets_nothing_and_backlog_is_reported() {
        let mut d = Dispatcher::new(members(), 5 * S, 1);
        let mut leaving = hb(0, 10);
        leaving.leaving = 1;
        d.heartbeat(&leaving, 0).unwrap();
        for seq in 0..5 {
            job(&mut d, seq);
        }
        assert!(d.next_assignment().is_none());
        assert!(d.backlogged());
    }

    #[test]
    fn a_remote_worker_lives_by_its_heartbeats_and_a_new_host_is_a_restart() {
        let mut d = Dispatcher::new(members(), 5 * S, 2);
        let remote = |pid| Heartbeat {
            remote_host: 0xab,
            ..hb(7, pid)
        };
        d.heartbeat(&remote(10), 0).unwrap();
        let id = job(&mut d, 0);
        assert_eq!(d.next_assignment().map(|a| a.worker), Some(7));
        // Its pid is another host's: no process check, only the timeout.
        assert!(d.tick(S, |_| false).is_empty());
        assert_eq!(d.next_assignment(), None, "still out on worker 7");
        // The same pid on another host is another process: its job goes out again.
        d.heartbeat(
            &Heartbeat {
                remote_host: 0xcd,
                ..remote(10)
            },
            2 * S,
        )
        .unwrap();
        let again = d.next_assignment().unwrap();
        assert_eq!(
            (again.worker, again.header.job_id, again.header.attempt),
            (7, id, 2)
        );
        // Silent past the timeout: gone, and the retried job fails with it.
        let failed = d.tick(8 * S, |_| true);
        assert_eq!(failed.len(), 1);
    }

    #[test]
    fn only_the_runs_workers_join_and_only_their_own_jobs_are_retired() {
        let mut d = Dispatcher::new(members(), 5 * S, 4);
        let remote = |worker, host| Heartbeat {
            remote_host: host,
            ..hb(worker, 10)
        };
        for (forged, why) in [
            (hb(5, 10), "a worker id this run does not have"),
            (remote(0, 0xab), "a local worker's id from another host"),
            (remote(7, 0), "a remote worker's id from this host"),
            (hb(1, u32::MAX), "a pid no process has"),
        ] {
            assert_eq!(d.heartbeat(&forged, 0), Err(why));
        }
        assert_eq!(d.workers(), 0, "no forged worker joined");
        d.heartbeat(&hb(0, 10), 0).unwrap();
        d.heartbeat(&hb(1, 11), 0).unwrap();
        let a = job(&mut d, 0);
        assert_eq!(d.next_assignment().map(|a| a.worker), Some(0));
        // Worker 1 never had job a: its completion does not retire it.
        assert!(d.done(a, 1).is_err());
        assert_eq!(d.unfinished(), 1);
        d.done(a, 0).unwrap();
        assert_eq!(d.unfinished(), 0);
        // A completion of a job no longer open changes nothing.
        assert_eq!(d.done(a, 1), Ok(()));
        assert_eq!(d.done(999, 1), Ok(()));
    }
}
