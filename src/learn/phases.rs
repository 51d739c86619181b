//! Where a step's time goes: each phase of `Envs::step` (`super::run`) on the wall clock and
//! on the process's CPU clock, as `caql bench` reports them.

/// Seconds per phase of `Envs::step`, summed over steps, on one clock.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct PhaseTimes {
    /// The backend's Q-values, D_t and belief keys of the current beliefs.
    pub observe: f64,
    /// ABAP's nearest-play search.
    pub search: f64,
    /// The rules' joint actions (BAP, exploration).
    pub choose: f64,
    /// The true dynamics and the observations.
    pub dynamics: f64,
    /// The belief filter (and the next beliefs' Q-values when learning), with the plays
    /// entering the history beside it.
    pub filter: f64,
    /// The theta update.
    pub learn: f64,
    /// The episodes' ends and resets.
    pub resets: f64,
}

impl PhaseTimes {
    /// The phases in step order, by the names `caql bench` gives them.
    pub fn named(&self) -> [(&'static str, f64); 7] {
        [
            ("observe", self.observe),
            ("search", self.search),
            ("choose", self.choose),
            ("dynamics", self.dynamics),
            ("filter", self.filter),
            ("learn", self.learn),
            ("resets", self.resets),
        ]
    }

    fn since(&self, before: &PhaseTimes) -> PhaseTimes {
        PhaseTimes {
            observe: self.observe - before.observe,
            search: self.search - before.search,
            choose: self.choose - before.choose,
            dynamics: self.dynamics - before.dynamics,
            filter: self.filter - before.filter,
            learn: self.learn - before.learn,
            resets: self.resets - before.resets,
        }
    }
}

/// Where a step's time goes: each phase of `Envs::step` on the wall clock and on the
/// process's CPU clock (all threads: over the wall seconds, the cores it kept busy).
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct Phases {
    pub wall: PhaseTimes,
    pub cpu: PhaseTimes,
    /// Wall seconds of the plays entering the history: serial, and beside the filter, so
    /// inside `filter`'s time rather than added to it (it takes a core from the filter while
    /// it runs).
    pub insert: f64,
    /// Not seconds: the nearest-play searches made (one per distinct key whose plays a rule
    /// reads), so that the search's time can be read per search.
    pub searches: f64,
    /// Not seconds: the environments that started a step from the initial belief (just
    /// reset). Each adds to every state of that belief's support in the update, so their
    /// number per step, against the support's size, tells what the update costs.
    pub initial: f64,
}

impl Phases {
    /// `self - before`, phase by phase.
    pub fn since(&self, before: &Phases) -> Phases {
        Phases {
            wall: self.wall.since(&before.wall),
            cpu: self.cpu.since(&before.cpu),
            insert: self.insert - before.insert,
            searches: self.searches - before.searches,
            initial: self.initial - before.initial,
        }
    }
}

/// The wall clock and the process's CPU clock at the start of a phase.
pub(super) struct Clock {
    wall: std::time::Instant,
    cpu: f64,
}

impl Clock {
    pub(super) fn start() -> Clock {
        Clock {
            wall: std::time::Instant::now(),
            cpu: crate::cpu_time::process_seconds(),
        }
    }

    /// Adds the wall and CPU seconds since the last lap to a phase's, and starts the next.
    pub(super) fn lap(&mut self, wall: &mut f64, cpu: &mut f64) {
        let next = Clock::start();
        *wall += (next.wall - self.wall).as_secs_f64();
        *cpu += next.cpu - self.cpu;
        *self = next;
    }
}
