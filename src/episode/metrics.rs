//! Infraction metrics (protocol section 6): pure functions over per-frame logs.
//!
//! An event of a kind is counted at frame i when its per-frame value has risen by more
//! than the threshold since frame i - skip; testing then resumes at frame i + recount + 1
//! (CARLA 0.8's `metrics.py` adds `recount`, then its loop adds 1), so one long incursion
//! is one event. Two deliberate differences from CARLA 0.8's code:
//! for i < skip we compare with frame 0 (CARLA's negative index wrapped to the episode's
//! end), and every kind has its own recount jump (CARLA's off-road and opposite-lane
//! counters shared one).

use super::FrameRecord;

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EventKind {
    Sidewalk,
    OppositeLane,
    CollisionOther,
    CollisionVehicles,
    CollisionPedestrians,
}

impl EventKind {
    pub const ALL: [EventKind; 5] = [
        EventKind::Sidewalk,
        EventKind::OppositeLane,
        EventKind::CollisionOther,
        EventKind::CollisionVehicles,
        EventKind::CollisionPedestrians,
    ];

    pub fn name(self) -> &'static str {
        match self {
            EventKind::Sidewalk => "sidewalk",
            EventKind::OppositeLane => "opposite_lane",
            EventKind::CollisionOther => "collision_other",
            EventKind::CollisionVehicles => "collision_vehicles",
            EventKind::CollisionPedestrians => "collision_pedestrians",
        }
    }

    pub fn is_collision(self) -> bool {
        !matches!(self, EventKind::Sidewalk | EventKind::OppositeLane)
    }

    /// (skip, recount, threshold) from the protocol's table.
    pub fn rule(self) -> (usize, usize, f64) {
        match self {
            EventKind::Sidewalk => (10, 20, 0.3),
            EventKind::OppositeLane => (10, 20, 0.4),
            EventKind::CollisionOther => (10, 20, 400.0),
            EventKind::CollisionVehicles => (10, 30, 400.0),
            EventKind::CollisionPedestrians => (5, 100, 300.0),
        }
    }

    /// The per-frame value this kind watches. The protocol's off-road value is "the
    /// fraction off-road (sidewalk or beyond)": the footprint share not on road surface.
    pub fn value(self, f: &FrameRecord) -> f64 {
        match self {
            EventKind::Sidewalk => f.off_road,
            EventKind::OppositeLane => f.opposite_lane,
            EventKind::CollisionOther => f.collision_other,
            EventKind::CollisionVehicles => f.collision_vehicles,
            EventKind::CollisionPedestrians => f.collision_pedestrians,
        }
    }
}

/// The event rules as canonical text, for the suite's scoring fingerprint: any change to
/// a threshold, skip, recount or to how they are applied must change it.
pub fn rules_text() -> String {
    let mut t = String::from("rise-vs-frame(i-skip),i<skip-vs-frame0,resume-at-i+recount+1,own-recount-per-kind,km-2d:");
    for k in EventKind::ALL {
        let (skip, recount, threshold) = k.rule();
        t.push_str(&format!("{}={skip}/{recount}/{threshold:?},", k.name()));
    }
    t
}

/// Frame indices at which events happen in a series, by the skip / recount rule: after
/// an event at i the next frame tested is i + recount + 1, as in CARLA 0.8.
pub fn events(values: &[f64], skip: usize, recount: usize, threshold: f64) -> Vec<usize> {
    let mut out = Vec::new();
    let mut i = 1;
    while i < values.len() {
        if values[i] - values[i.saturating_sub(skip)] > threshold {
            out.push(i);
            i += recount;
        }
        i += 1;
    }
    out
}

/// Events of one kind in an episode log.
pub fn kind_events(log: &[FrameRecord], kind: EventKind) -> Vec<usize> {
    let v: Vec<f64> = log.iter().map(|f| kind.value(f)).collect();
    let (skip, recount, threshold) = kind.rule();
    events(&v, skip, recount, threshold)
}

/// Km driven: the sum of frame-to-frame 2D distances.
pub fn km_driven(log: &[FrameRecord]) -> f64 {
    log.windows(2).map(|w| ((w[1].x - w[0].x).powi(2) + (w[1].y - w[0].y).powi(2)).sqrt()).sum::<f64>() / 1000.0
}

/// Event counts per kind, in `EventKind::ALL` order. Ordered, so that a set of episode
/// outcomes can key on them whole (`experiment::report::alike`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Default, serde::Serialize, serde::Deserialize)]
pub struct EventCounts {
    pub sidewalk: u32,
    pub opposite_lane: u32,
    pub collision_other: u32,
    pub collision_vehicles: u32,
    pub collision_pedestrians: u32,
}

impl EventCounts {
    pub fn of(log: &[FrameRecord]) -> EventCounts {
        let n = |k| kind_events(log, k).len() as u32;
        EventCounts {
            sidewalk: n(EventKind::Sidewalk),
            opposite_lane: n(EventKind::OppositeLane),
            collision_other: n(EventKind::CollisionOther),
            collision_vehicles: n(EventKind::CollisionVehicles),
            collision_pedestrians: n(EventKind::CollisionPedestrians),
        }
    }
    pub fn get(&self, k: EventKind) -> u32 {
        match k {
            EventKind::Sidewalk => self.sidewalk,
            EventKind::OppositeLane => self.opposite_lane,
            EventKind::CollisionOther => self.collision_other,
            EventKind::CollisionVehicles => self.collision_vehicles,
            EventKind::CollisionPedestrians => self.collision_pedestrians,
        }
    }
    pub fn add(&mut self, o: &EventCounts) {
        self.sidewalk += o.sidewalk;
        self.opposite_lane += o.opposite_lane;
        self.collision_other += o.collision_other;
        self.collision_vehicles += o.collision_vehicles;
        self.collision_pedestrians += o.collision_pedestrians;
    }
    /// The events counted since `earlier`, the counts of a prefix of the same log (a
    /// longer log never loses an event, so no count goes below zero).
    pub fn since(&self, earlier: &EventCounts) -> EventCounts {
        EventCounts {
            sidewalk: self.sidewalk - earlier.sidewalk,
            opposite_lane: self.opposite_lane - earlier.opposite_lane,
            collision_other: self.collision_other - earlier.collision_other,
            collision_vehicles: self.collision_vehicles - earlier.collision_vehicles,
            collision_pedestrians: self.collision_pedestrians - earlier.collision_pedestrians,
        }
    }
    pub fn collisions(&self) -> u32 {
        self.collision_other + self.collision_vehicles + self.collision_pedestrians
    }
}

/// Collision events at which the ego was moving (faster than `min_speed` m/s): the ones
/// it can have caused. A car standing still that is walked or driven into is not at fault.
pub fn moving_collisions(log: &[FrameRecord], min_speed: f64) -> u32 {
    EventKind::ALL
        .iter()
        .filter(|k| k.is_collision())
        .map(|&k| kind_events(log, k).iter().filter(|&&i| (i.saturating_sub(3)..=i).any(|j| log[j].speed.abs() > min_speed)).count() as u32)
        .sum()
}

/// "km per infraction": total km over the events; `None` when there are none (the
/// report then says "more than X km").
pub fn km_per(km: f64, events: u32) -> Option<f64> {
    (events > 0).then(|| km / events as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_long_incursion_is_one_event() {
        let mut v = vec![0.0; 100];
        for x in v.iter_mut().take(60).skip(20) {
            *x = 0.8;
        }
        assert_eq!(events(&v, 10, 20, 0.3), vec![20]);
    }

    #[test]
    fn a_second_incursion_after_the_recount_is_counted() {
        let mut v = vec![0.0; 120];
        for (i, x) in v.iter_mut().enumerate() {
            if (10..15).contains(&i) || (50..55).contains(&i) {
                *x = 0.5;
            }
        }
        assert_eq!(events(&v, 10, 20, 0.3), vec![10, 50]);
        // Within the recount window the second rise is skipped.
        assert_eq!(events(&v, 10, 60, 0.3), vec![10]);
    }

    #[test]
    fn testing_resumes_one_frame_after_the_recount_as_in_carla() {
        // A hit at frame 120 (0 -> 500) and a second rise at frame 131 (500 -> 3510), inside
        // the first event's recount window. CARLA resumes at 120 + 20 + 1 = 141, where the
        // rise against frame 131 is 0: one event. Resuming at 140 would compare 3510 with
        // frame 130's 500 and count a second one.
        let v: Vec<f64> = (0..200)
            .map(|i| {
                if i >= 131 {
                    3510.0
                } else if i >= 120 {
                    500.0
                } else {
                    0.0
                }
            })
            .collect();
        assert_eq!(events(&v, 10, 20, 400.0), vec![120]);
        // A rise that is still there at the resume frame is counted there.
        let w: Vec<f64> = (0..200)
            .map(|i| {
                if i >= 141 {
                    3510.0
                } else if i >= 120 {
                    500.0
                } else {
                    0.0
                }
            })
            .collect();
        assert_eq!(events(&w, 10, 20, 400.0), vec![120, 141]);
        // recount 0: the next frame is tested.
        assert_eq!(events(&[0.0, 1.0, 2.0, 3.0], 1, 0, 0.5), vec![1, 2, 3]);
    }

    #[test]
    fn early_frames_compare_with_frame_zero_not_the_end() {
        // CARLA's code compared frame 3 with frame 3 - 10 = the end of the episode.
        let mut v = vec![0.0; 30];
        v[3] = 0.5;
        v[29] = 1.0;
        assert_eq!(events(&v, 10, 20, 0.3), vec![3, 29]);
        let start_on_sidewalk = vec![0.6; 30];
        assert!(events(&start_on_sidewalk, 10, 20, 0.3).is_empty());
    }

    #[test]
    fn impulse_must_rise_by_more_than_the_threshold() {
        let v: Vec<f64> = (0..50).map(|i| i as f64 * 30.0).collect();
        // 30 per frame: 300 over 10 frames is not more than 400; over skip 20 it would be.
        assert!(events(&v, 10, 20, 400.0).is_empty());
        assert_eq!(events(&v, 20, 100, 400.0), vec![14]);
    }

    fn log(n: usize, f: impl Fn(usize, &mut FrameRecord)) -> Vec<FrameRecord> {
        (0..n)
            .map(|i| {
                let mut r = FrameRecord {
                    frame: i as u64,
                    time: i as f64 * 0.1,
                    x: i as f64,
                    y: 0.0,
                    yaw: 0.0,
                    speed: 10.0,
                    steer: 0.0,
                    throttle: 0.0,
                    brake: 0.0,
                    command: 2,
                    opposite_lane: 0.0,
                    off_road: 0.0,
                    sidewalk: 0.0,
                    collision_vehicles: 0.0,
                    collision_pedestrians: 0.0,
                    collision_other: 0.0,
                    remaining: 0.0,
                    goal_distance: 0.0,
                };
                f(i, &mut r);
                r
            })
            .collect()
    }

    #[test]
    fn each_kind_reads_its_own_value_with_its_own_rule() {
        // Two pedestrian hits 60 frames apart: recount 100 merges them into one.
        let l = log(300, |i, r| {
            r.collision_pedestrians = if i >= 200 {
                1000.0
            } else if i >= 140 {
                500.0
            } else {
                0.0
            }
        });
        assert_eq!(kind_events(&l, EventKind::CollisionPedestrians), vec![140]);
        // The same series as vehicle impulse: recount 30 keeps them apart.
        let l = log(300, |i, r| {
            r.collision_vehicles = if i >= 200 {
                1000.0
            } else if i >= 140 {
                500.0
            } else {
                0.0
            }
        });
        assert_eq!(kind_events(&l, EventKind::CollisionVehicles), vec![140, 200]);
        // 350 kg m/s: over the pedestrian threshold (300), under the others (400).
        let l = log(50, |i, r| {
            let v = if i >= 20 { 350.0 } else { 0.0 };
            r.collision_pedestrians = v;
            r.collision_other = v;
        });
        let e = EventCounts::of(&l);
        assert_eq!((e.collision_pedestrians, e.collision_other), (1, 0));
        // Opposite lane needs more than 0.4; off-road more than 0.3.
        let l = log(50, |i, r| {
            if i >= 10 {
                r.opposite_lane = 0.35;
                r.off_road = 0.35;
            }
        });
        let e = EventCounts::of(&l);
        assert_eq!((e.opposite_lane, e.sidewalk), (0, 1));
        assert_eq!(e.collisions(), 0);
    }

    #[test]
    fn km_driven_sums_frame_to_frame_distances() {
        // 1 m per frame along x, 1000 frames: 0.999 km.
        let l = log(1000, |_, _| {});
        assert!((km_driven(&l) - 0.999).abs() < 1e-12);
        let l = log(3, |i, r| r.y = if i == 1 { 3.0 } else { 0.0 });
        // (0,0) -> (1,3) -> (2,0): 2 sqrt(10) m.
        assert!((km_driven(&l) - 2.0 * 10f64.sqrt() / 1000.0).abs() < 1e-15);
    }

    #[test]
    fn km_per_infraction() {
        assert_eq!(km_per(12.0, 4), Some(3.0));
        assert_eq!(km_per(12.0, 0), None);
    }
}
