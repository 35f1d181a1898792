//! Sessions made of activities ([`SimSession::generate_plan`]): exercises with the
//! instrumented foot planted (squats, sit-to-stand, sitting, lunge, step-down, standing)
//! and motions outside the fixed-foot model (walking, stepping, jumps, hops, a stumble),
//! for which the chain's root, the foot, moves in the world. Every sensor's signals are
//! the central differences of its world pose `root ∘ chain ∘ artefact ∘ mount`, so they
//! are exact for the motion, flight and landings included; the truth is the contract
//! angles of the chain on every frame. docs/simulator.md, "Activities".

use nalgebra::{Matrix3, Rotation3, Vector3};
use rand::{RngExt, SeedableRng, rngs::StdRng};

pub use super::mount::{MountChange, MountChangeKind};
use super::realism::{Impact, Pose, Realizer, signals_of_pose, statics};
use super::{
    AngleSource, DEG, ErrorState, KneeCoupling, SimConfig, SimSession, corrupt, draw_errors,
    joint_state, normal, sample_times, smoothstep7, truth_angles,
};
use imupose_model::kinematics::{GRAVITY, LegModel, N_JOINTS, chain};
use imupose_model::orientation::rotation_vector;
use imupose_types::{ImuSample, SensorId};

/// One activity of a plan. Every activity starts and ends in quiet standing (the posture
/// the subject stands in then: stepping and walking change where and how the foot stands).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Activity {
    /// Quiet standing with the session's postural sway, `seconds` long.
    Standing {
        /// Duration, s.
        seconds: f64,
    },
    /// Squats: `reps` of `period_s` (2–8 s: slow to fast), knee to `knee_deg` (±10 % per
    /// repetition); single-leg (hip adduction 5–10°, hip IR, ankle adduction, 10° of trunk
    /// lean) or double-leg (25° of lean, no adduction).
    Squat {
        /// Repetitions.
        reps: usize,
        /// One repetition, s.
        period_s: f64,
        /// Peak knee flexion, degrees.
        knee_deg: f64,
        /// Single-leg (true) or double-leg.
        single_leg: bool,
    },
    /// Sit-to-stand, both feet planted: `reps` of sitting down and standing up, `move_s`
    /// each way, `sit_s` seated between; knee to `knee_deg` (75–95°), the pelvis leaning
    /// `lean_deg` forward at seat-off (a trunk lean of 40–60° is ≈3/4 hip, Tully 2005 \[40\]),
    /// a seat-contact transient as the subject sits.
    SitToStand {
        /// Repetitions.
        reps: usize,
        /// Sitting down, and standing up, s each.
        move_s: f64,
        /// Seated between, s.
        sit_s: f64,
        /// Knee flexion seated, degrees.
        knee_deg: f64,
        /// Pelvis forward lean at seat-off, degrees.
        lean_deg: f64,
    },
    /// Sitting down on a chair, sitting still for `seconds` (the phase "sitting"), standing
    /// up (phases "sit_to_stand" either side).
    Sitting {
        /// Seated, s.
        seconds: f64,
    },
    /// Forward lunges with the instrumented foot in front and planted: knee to `knee_deg`.
    Lunge {
        /// Repetitions.
        reps: usize,
        /// One repetition, s.
        period_s: f64,
        /// Peak knee flexion, degrees.
        knee_deg: f64,
    },
    /// Step-downs: standing on a step on the instrumented leg, the other foot lowered to
    /// the floor and back; knee to `knee_deg`, the pelvis dropping on the free side.
    StepDown {
        /// Repetitions.
        reps: usize,
        /// One repetition, s.
        period_s: f64,
        /// Peak knee flexion, degrees.
        knee_deg: f64,
    },
    /// Walking: `cycles` gait cycles of `cycle_s` (the instrumented foot leaves the floor in
    /// each swing, 40 % of the cycle), ramped in and out over half a cycle with the foot
    /// planted; ≈0.6 m per cycle, straight ahead.
    Walk {
        /// Gait cycles.
        cycles: usize,
        /// One cycle, s.
        cycle_s: f64,
    },
    /// Stepping with the instrumented foot: lifted and put down `forward_m` ahead,
    /// `medial_m` towards the other foot and turned out by `turn_out_deg`, over `seconds`;
    /// the subject then stands on it in the new posture.
    Step {
        /// Forward displacement, m.
        forward_m: f64,
        /// Medial displacement, m.
        medial_m: f64,
        /// Toe-out turn, degrees.
        turn_out_deg: f64,
        /// Duration of the step, s.
        seconds: f64,
    },
    /// A countermovement jump on both legs (crouch to `crouch_knee_deg`, flight, landing on
    /// the same floor; with `drop_m` > 0 a drop landing: off a box that high, the floor then
    /// `drop_m` lower).
    Jump {
        /// Knee flexion of the countermovement, degrees.
        crouch_knee_deg: f64,
        /// Height of the box dropped from, m (0: a jump on the spot).
        drop_m: f64,
    },
    /// Single-leg hops on the instrumented leg.
    Hop {
        /// Hops.
        hops: usize,
    },
    /// A stumble: the instrumented foot is caught and jerked 12 cm forward in 0.25 s with
    /// the trunk thrown forward, then recovered.
    Stumble,
    /// A turn of the trunk over the planted instrumented foot (to the clinician, to a
    /// screen) and back: the pelvis turns by about `deg` (5–25°) over `move_s`, holds it
    /// `hold_s` (2–15 s) and turns back over `move_s`. `hip_share` of it (0.7–0.9) is the
    /// stance hip's internal rotation (positive `deg`: internal, the pelvis turning
    /// towards the instrumented side; negative: external), the rest the tibia's rotation
    /// over the foot (ankle internal rotation) in the same sense of heading; the knee,
    /// extended, takes none. Phase "turned" (in the model: the foot stays planted).
    Turn {
        /// Hip internal rotation plus the ankle's share, degrees (signed: see above).
        deg: f64,
        /// Held, s.
        hold_s: f64,
        /// Turning there, and back, s each.
        move_s: f64,
        /// Share of the turn at the hip (the rest at the ankle).
        hip_share: f64,
    },
    /// A weight shift while standing: the pelvis sways over the planted foot by `deg` of
    /// ankle adduction (positive: the shank tilting about the foot's anterior axis as ankle
    /// adduction), the hip's adduction keeping the pelvis level, with `ap_deg` of ankle
    /// flexion (the hip's flexion keeping the pelvis' tilt); over 1 s, held, back over 1 s,
    /// `seconds` in all. Phase "weight_shift" (in the model).
    WeightShift {
        /// Ankle adduction, degrees (signed).
        deg: f64,
        /// Ankle flexion, degrees (signed).
        ap_deg: f64,
        /// Duration, s (at least 2).
        seconds: f64,
    },
    /// A relaxed knee while standing: the knee flexes by `knee_deg` (5–15°) over 1.2 s,
    /// dorsiflexion 0.35× of it, the pelvis dropping on that side by 0.2× of it (hip
    /// abduction), held, and back over 1.2 s, `seconds` in all. Phase "relaxed_knee" (in
    /// the model).
    RelaxedKnee {
        /// Knee flexion, degrees.
        knee_deg: f64,
        /// Duration, s (at least 2.4).
        seconds: f64,
    },
    /// Turning on the spot by `deg` (e.g. 180° between walking away and back) in `steps`
    /// steps: each a pivot of the pelvis over the planted foot by `deg / steps` (three
    /// quarters hip internal rotation, one quarter ankle rotation, as [`Activity::Turn`]),
    /// then the foot lifted and put down under the turned pelvis in the standing posture.
    /// Phase "turning" (out of the model: the foot leaves the floor in each step).
    TurnOnSpot {
        /// Total turn, degrees (signed as [`Activity::Turn`]'s).
        deg: f64,
        /// Steps of the instrumented foot.
        steps: usize,
    },
    /// A sensor slips on its segment while the next activities go on: from `after_s` after
    /// this point of the plan, over `over_s` (≈1 s), its mount turns by `heading_deg` about
    /// the segment's long axis (a strap sliding round the limb: the tibia's and thigh's
    /// position turns with it) and `tilt_deg` about the segment's anterior and medio-
    /// lateral axes. Takes no time itself; the body does not move (the truth is unchanged).
    /// [`Annotations::mount_changes`] records it.
    Slip {
        /// Which sensor.
        sensor: SensorId,
        /// Turn about the segment's long axis, degrees.
        heading_deg: f64,
        /// Tilt about the segment's anterior (x) and medio-lateral (y) axes, degrees.
        tilt_deg: [f64; 2],
        /// Delay from this point of the plan, s.
        after_s: f64,
        /// Duration of the slip, s.
        over_s: f64,
    },
    /// A sensor re-strapped while the subject stands still for `seconds` (at least 4): from
    /// 1 s in, over up to 3 s, its mount turns to a new one, `heading_deg` about the
    /// segment's long axis and `tilt_deg` as [`Activity::Slip`]'s from the session's first
    /// mount (whatever slips moved it by before). Phase "restrap" (in the model: the body
    /// stands; the truth is unchanged). [`Annotations::mount_changes`] records it.
    Restrap {
        /// Which sensor.
        sensor: SensorId,
        /// Turn about the segment's long axis, degrees.
        heading_deg: f64,
        /// Tilt about the segment's anterior (x) and medio-lateral (y) axes, degrees.
        tilt_deg: [f64; 2],
        /// Standing, s.
        seconds: f64,
    },
}

/// What a phase is (its name is the evaluator's key).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum PhaseKind {
    /// Quiet standing.
    Standing,
    /// Squats (single- or double-leg).
    Squat,
    /// Sitting down or standing up.
    SitToStand,
    /// Sitting still.
    Sitting,
    /// Lunges.
    Lunge,
    /// Step-downs.
    StepDown,
    /// Walking.
    Walking,
    /// Stepping with the instrumented foot.
    Stepping,
    /// A jump.
    Jump,
    /// A drop landing.
    DropLanding,
    /// Hops.
    Hop,
    /// A stumble.
    Stumble,
    /// Standing with the trunk turned over the planted foot (turning there and back
    /// included).
    Turned,
    /// A weight shift while standing.
    WeightShift,
    /// A relaxed knee while standing.
    RelaxedKnee,
    /// Turning on the spot (steps of the instrumented foot).
    Turning,
    /// Standing while a sensor is re-strapped.
    Restrap,
}

impl PhaseKind {
    /// "standing", "squat", "sit_to_stand", "sitting", "lunge", "step_down", "walking",
    /// "stepping", "jump", "drop_landing", "hop", "stumble", "turned", "weight_shift",
    /// "relaxed_knee", "turning", "restrap".
    pub fn name(self) -> &'static str {
        match self {
            PhaseKind::Standing => "standing",
            PhaseKind::Squat => "squat",
            PhaseKind::SitToStand => "sit_to_stand",
            PhaseKind::Sitting => "sitting",
            PhaseKind::Lunge => "lunge",
            PhaseKind::StepDown => "step_down",
            PhaseKind::Walking => "walking",
            PhaseKind::Stepping => "stepping",
            PhaseKind::Jump => "jump",
            PhaseKind::DropLanding => "drop_landing",
            PhaseKind::Hop => "hop",
            PhaseKind::Stumble => "stumble",
            PhaseKind::Turned => "turned",
            PhaseKind::WeightShift => "weight_shift",
            PhaseKind::RelaxedKnee => "relaxed_knee",
            PhaseKind::Turning => "turning",
            PhaseKind::Restrap => "restrap",
        }
    }

    /// Whether the instrumented foot stays planted through such a phase (the fixed-foot
    /// chain holds).
    pub fn in_model(self) -> bool {
        !matches!(
            self,
            PhaseKind::Walking
                | PhaseKind::Stepping
                | PhaseKind::Jump
                | PhaseKind::DropLanding
                | PhaseKind::Hop
                | PhaseKind::Stumble
                | PhaseKind::Turning
        )
    }

    /// Every kind, in the order above.
    pub const ALL: [PhaseKind; 17] = [
        PhaseKind::Standing,
        PhaseKind::Squat,
        PhaseKind::SitToStand,
        PhaseKind::Sitting,
        PhaseKind::Lunge,
        PhaseKind::StepDown,
        PhaseKind::Walking,
        PhaseKind::Stepping,
        PhaseKind::Jump,
        PhaseKind::DropLanding,
        PhaseKind::Hop,
        PhaseKind::Stumble,
        PhaseKind::Turned,
        PhaseKind::WeightShift,
        PhaseKind::RelaxedKnee,
        PhaseKind::Turning,
        PhaseKind::Restrap,
    ];
}

/// One phase of a plan session.
#[derive(Clone, Debug, PartialEq)]
pub struct Phase {
    /// Start, s (session clock).
    pub t0: f64,
    /// End, s.
    pub t1: f64,
    /// What it is.
    pub kind: PhaseKind,
    /// The instrumented foot stays planted (at rest on the floor) through the whole phase.
    pub foot_planted: bool,
    /// The intervals in which the instrumented foot is not at rest on the floor: (foot-off,
    /// foot-on), s. Foot-off is the first instant its frame moves (lift-off, take-off, the
    /// stumble's jerk); foot-on the first instant it is at rest again (after the landing's
    /// settling, 15–40 ms after touch-down).
    pub foot_off: Vec<(f64, f64)>,
    /// Touch-downs and other impacts in the phase (landing, heel strike, seat contact), s.
    pub impacts: Vec<f64>,
    /// For a squat phase: the set's index, the plan's [`Activity::Squat`]s counted from 0
    /// (`None` for every other phase).
    pub set: Option<usize>,
}

/// A turn of the trunk over the planted foot ([`Activity::Turn`]) as drawn.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TurnMark {
    /// Start of the turn, s.
    pub t0: f64,
    /// The turn reached and held from here ...
    pub hold_from: f64,
    /// ... to here, s.
    pub hold_to: f64,
    /// Back at the standing, s.
    pub t1: f64,
    /// Contract hip internal rotation added while held, degrees.
    pub hip_ir_deg: f64,
    /// Contract ankle internal rotation added while held, degrees.
    pub ankle_ir_deg: f64,
    /// The pelvis' heading change while held (about the vertical, counter-clockwise from
    /// above positive), degrees.
    pub pelvis_deg: f64,
}

/// The annotations of a plan session.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Annotations {
    /// Consecutive phases covering the session, in time order.
    pub phases: Vec<Phase>,
    /// The trunk turns ([`Activity::Turn`]), in time order.
    pub turns: Vec<TurnMark>,
    /// Sensor slips and re-straps, in time order of their start.
    pub mount_changes: Vec<MountChange>,
}

impl Annotations {
    /// The phase at `t` (s), if any.
    pub fn phase_at(&self, t: f64) -> Option<&Phase> {
        self.phases.iter().find(|p| p.t0 <= t && t < p.t1)
    }

    /// Whether the instrumented foot is at rest on the floor at `t` (s).
    pub fn foot_planted_at(&self, t: f64) -> bool {
        !self
            .phases
            .iter()
            .flat_map(|p| &p.foot_off)
            .any(|&(a, b)| a <= t && t < b)
    }

    /// Every (foot-off, foot-on) interval of the session, in time order.
    pub fn foot_off(&self) -> Vec<(f64, f64)> {
        self.phases
            .iter()
            .flat_map(|p| p.foot_off.clone())
            .collect()
    }
}

/// Ready-made plans.
pub struct Plans;

impl Plans {
    /// Exercises with the instrumented foot planted, ≈150 s: standing, single-leg squats
    /// slow, normal and fast, double-leg squats, sit-to-stands, sitting, lunges,
    /// step-downs, with standing between.
    pub fn exercises() -> Vec<Activity> {
        use Activity::*;
        vec![
            Standing { seconds: 6.0 },
            Squat {
                reps: 3,
                period_s: 6.0,
                knee_deg: 70.0,
                single_leg: true,
            },
            Standing { seconds: 2.0 },
            Squat {
                reps: 3,
                period_s: 3.5,
                knee_deg: 80.0,
                single_leg: true,
            },
            Standing { seconds: 2.0 },
            Squat {
                reps: 3,
                period_s: 2.2,
                knee_deg: 60.0,
                single_leg: true,
            },
            Standing { seconds: 2.0 },
            Squat {
                reps: 3,
                period_s: 3.5,
                knee_deg: 90.0,
                single_leg: false,
            },
            Standing { seconds: 2.0 },
            SitToStand {
                reps: 3,
                move_s: 1.6,
                sit_s: 1.0,
                knee_deg: 85.0,
                lean_deg: 40.0,
            },
            Standing { seconds: 2.0 },
            Sitting { seconds: 8.0 },
            Standing { seconds: 2.0 },
            Lunge {
                reps: 3,
                period_s: 3.0,
                knee_deg: 90.0,
            },
            Standing { seconds: 2.0 },
            StepDown {
                reps: 3,
                period_s: 3.0,
                knee_deg: 60.0,
            },
            Standing { seconds: 4.0 },
        ]
    }

    /// Motions outside the fixed-foot model, each between quiet standings, ≈60 s:
    /// walking, stepping, a jump, a drop landing, hops, a stumble.
    pub fn out_of_model() -> Vec<Activity> {
        use Activity::*;
        vec![
            Standing { seconds: 6.0 },
            Walk {
                cycles: 5,
                cycle_s: 1.1,
            },
            Standing { seconds: 4.0 },
            Step {
                forward_m: 0.15,
                medial_m: -0.08,
                turn_out_deg: 10.0,
                seconds: 0.9,
            },
            Standing { seconds: 4.0 },
            Jump {
                crouch_knee_deg: 60.0,
                drop_m: 0.0,
            },
            Standing { seconds: 4.0 },
            Jump {
                crouch_knee_deg: 30.0,
                drop_m: 0.3,
            },
            Standing { seconds: 4.0 },
            Hop { hops: 3 },
            Standing { seconds: 4.0 },
            Stumble,
            Standing { seconds: 4.0 },
        ]
    }

    /// Both, exercises first.
    pub fn everything() -> Vec<Activity> {
        let mut v = Plans::exercises();
        v.extend(Plans::out_of_model().into_iter().skip(1));
        v
    }

    /// A whole clinic session of about `minutes` (3–30; at least two sets), drawn from
    /// `seed` (a stream of its own: the body, sensors and timing are the config's): a first
    /// quiet standing of 8–12 s, then sets of 5–10 single-leg squats (periods 2.8–4.5 s,
    /// knee 60–90°) with rests between in which the body does what patients do, one to
    /// three of: a trunk turn over the stance foot (±5–25°, held 2–15 s, 70–90 % at the
    /// hip), a weight shift (2–4° of ankle adduction), a relaxed knee (5–15°), a step to
    /// reposition the foot (to a place drawn around the first one: −6 to 8 cm forward,
    /// ±4 cm medial, ±10° of toe-out, so that the standing posture stays near the first),
    /// walking away and back (3–5 gait cycles, a turn on the spot of 160–200° in 4–6
    /// steps, 3–5 cycles back, a step to the mark, 0.7× the reposition's range: a new
    /// standing, its heading and posture changed), sitting on a chair for 5–30 s, and once
    /// a deck a sensor slip (2–8° about the segment's long axis with up to 30 % of it in
    /// tilt, over 0.7–1.5 s, during the next set's first repetitions) or, the next time, a
    /// re-strap (a new mount 3–15° about the long axis and up to 5° of tilt from the first,
    /// while standing 8–15 s); each item from a shuffled deck of eleven (three turns, two
    /// weight shifts, a relaxed knee, two steps, walking away and back, sitting, a slip or
    /// re-strap), so that every kind comes round within a few rests; 2–6 s of standing
    /// between items and 3–6 s before each set; 4–30 s of standing at the end (what fills
    /// the session up to its length). Sensor sizes: docs/simulator.md, "Whole sessions".
    pub fn session(seed: u64, minutes: f64) -> Vec<Activity> {
        use Activity::*;
        #[derive(Clone, Copy, PartialEq)]
        enum Rest {
            Turn,
            Shift,
            Knee,
            Step,
            WalkAway,
            Sit,
            /// a slip or a re-strap, in turn
            Mount,
        }
        const DECK: [Rest; 11] = [
            Rest::Turn,
            Rest::Turn,
            Rest::Turn,
            Rest::Shift,
            Rest::Shift,
            Rest::Knee,
            Rest::Step,
            Rest::Step,
            Rest::WalkAway,
            Rest::Sit,
            Rest::Mount,
        ];
        let mut rng = StdRng::seed_from_u64(seed ^ 0x7365_7373_696f_6e31);
        let total = minutes.clamp(1.0, 60.0) * 60.0;
        let u = |rng: &mut StdRng, lo: f64, hi: f64| rng.random_range(lo..hi);
        let sign = |rng: &mut StdRng| if rng.random::<bool>() { 1.0 } else { -1.0 };
        let sensor = |rng: &mut StdRng| {
            // straps slide most on the thigh
            let x: f64 = rng.random();
            if x < 0.5 {
                SensorId::Thigh
            } else if x < 0.8 {
                SensorId::Tibia
            } else {
                SensorId::Back
            }
        };
        let mut plan = vec![Standing {
            seconds: u(&mut rng, 8.0, 12.0),
        }];
        let mut t = plan[0].nominal_seconds();
        let mut deck: Vec<Rest> = Vec::new();
        // Where the foot stands against the first standing (forward m, medial m, toe-out
        // degrees): each step puts it at a new place drawn near the first, so that the
        // posture does not wander off step by step (a step adds its displacement and its
        // toe-out to the standing posture, `Builder::step`).
        let mut foot = [0.0f64; 3];
        let reposition = |rng: &mut StdRng, foot: &mut [f64; 3], scale: f64| {
            let to = [
                scale * rng.random_range(-0.06..0.08),
                scale * rng.random_range(-0.04..0.04),
                scale * rng.random_range(-10.0..10.0),
            ];
            let step = Step {
                forward_m: to[0] - foot[0],
                medial_m: to[1] - foot[1],
                turn_out_deg: to[2] - foot[2],
                seconds: rng.random_range(0.7..1.1),
            };
            *foot = to;
            step
        };
        let mut pending_slip: Option<Activity> = None;
        let mut next_is_slip: bool = rng.random();
        let mut sets = 0;
        loop {
            let reps = rng.random_range(5..=10usize);
            let period_s = u(&mut rng, 2.8, 4.5);
            let set = Squat {
                reps,
                period_s,
                knee_deg: u(&mut rng, 60.0, 90.0),
                single_leg: true,
            };
            let end = 5.0;
            if sets >= 2 && t + set.nominal_seconds() + end > total {
                break;
            }
            if let Some(slip) = pending_slip.take() {
                plan.push(slip);
            }
            t += set.nominal_seconds();
            plan.push(set);
            sets += 1;
            if t + 20.0 + end > total && sets >= 2 {
                break;
            }
            // the rest
            let items = match rng.random_range(0..10u32) {
                0..=2 => 1,
                3..=7 => 2,
                _ => 3,
            };
            let mut rest: Vec<Activity> = Vec::new();
            for i in 0..items {
                if deck.is_empty() {
                    deck = DECK.to_vec();
                    // Fisher–Yates
                    for j in (1..deck.len()).rev() {
                        let k = rng.random_range(0..=j);
                        deck.swap(j, k);
                    }
                }
                let item = deck.pop().unwrap();
                rest.push(Standing {
                    seconds: u(&mut rng, 2.0, 6.0),
                });
                match item {
                    Rest::Turn => rest.push(Turn {
                        deg: sign(&mut rng) * u(&mut rng, 5.0, 25.0),
                        hold_s: u(&mut rng, 2.0, 15.0),
                        move_s: u(&mut rng, 0.8, 1.5),
                        hip_share: u(&mut rng, 0.7, 0.9),
                    }),
                    Rest::Shift => rest.push(WeightShift {
                        deg: sign(&mut rng) * u(&mut rng, 2.0, 4.0),
                        ap_deg: u(&mut rng, -1.0, 1.0),
                        seconds: u(&mut rng, 3.0, 8.0),
                    }),
                    Rest::Knee => rest.push(RelaxedKnee {
                        knee_deg: u(&mut rng, 5.0, 15.0),
                        seconds: u(&mut rng, 3.0, 10.0),
                    }),
                    Rest::Step => rest.push(reposition(&mut rng, &mut foot, 1.0)),
                    Rest::WalkAway => {
                        let cycle_s = u(&mut rng, 1.0, 1.2);
                        rest.push(Walk {
                            cycles: rng.random_range(3..=5usize),
                            cycle_s,
                        });
                        rest.push(TurnOnSpot {
                            deg: sign(&mut rng) * u(&mut rng, 160.0, 200.0),
                            steps: rng.random_range(4..=6usize),
                        });
                        rest.push(Walk {
                            cycles: rng.random_range(3..=5usize),
                            cycle_s,
                        });
                        rest.push(Standing {
                            seconds: u(&mut rng, 0.5, 1.5),
                        });
                        rest.push(reposition(&mut rng, &mut foot, 0.7));
                    }
                    Rest::Sit => rest.push(Sitting {
                        seconds: u(&mut rng, 5.0, 30.0),
                    }),
                    Rest::Mount if next_is_slip => {
                        next_is_slip = false;
                        let h = sign(&mut rng) * u(&mut rng, 2.0, 8.0);
                        let tilt = [
                            u(&mut rng, -0.3, 0.3) * h.abs(),
                            u(&mut rng, -0.3, 0.3) * h.abs(),
                        ];
                        pending_slip = Some(Slip {
                            sensor: sensor(&mut rng),
                            heading_deg: h,
                            tilt_deg: tilt,
                            after_s: u(&mut rng, 1.0, 4.0),
                            over_s: u(&mut rng, 0.7, 1.5),
                        });
                        // (it slips in the next set; this rest item is a plain standing)
                        if i + 1 == items {
                            rest.push(Standing {
                                seconds: u(&mut rng, 1.0, 3.0),
                            });
                        }
                    }
                    Rest::Mount => {
                        next_is_slip = true;
                        let dir = u(&mut rng, 0.0, std::f64::consts::TAU);
                        let tilt = u(&mut rng, 0.0, 5.0);
                        rest.push(Restrap {
                            sensor: sensor(&mut rng),
                            heading_deg: sign(&mut rng) * u(&mut rng, 3.0, 15.0),
                            tilt_deg: [tilt * dir.cos(), tilt * dir.sin()],
                            seconds: u(&mut rng, 8.0, 15.0),
                        });
                    }
                }
            }
            rest.push(Standing {
                seconds: u(&mut rng, 3.0, 6.0),
            });
            t += rest.iter().map(Activity::nominal_seconds).sum::<f64>();
            plan.extend(rest);
        }
        // the final standing fills the session up to its length (at most 30 s)
        let last = u(&mut rng, 4.0, 6.0).max((total - t).min(30.0));
        plan.push(Standing { seconds: last });
        plan
    }
}

impl Activity {
    /// The activity's duration as planned, s (the plan's jitter of ±10 % on squat and
    /// sit-to-stand timing aside).
    pub fn nominal_seconds(&self) -> f64 {
        match *self {
            Activity::Standing { seconds } => seconds,
            Activity::Squat { reps, period_s, .. }
            | Activity::Lunge { reps, period_s, .. }
            | Activity::StepDown { reps, period_s, .. } => reps as f64 * period_s,
            Activity::SitToStand {
                reps,
                move_s,
                sit_s,
                ..
            } => reps as f64 * (2.0 * move_s + sit_s),
            Activity::Sitting { seconds } => seconds + 3.2,
            Activity::Walk { cycles, cycle_s } => cycle_s * (cycles as f64 + 0.5),
            Activity::Step { seconds, .. } => seconds + 0.05,
            Activity::Jump { .. } => 2.5,
            Activity::Hop { hops } => 2.0 * hops as f64,
            Activity::Stumble => 0.85,
            Activity::Turn { hold_s, move_s, .. } => hold_s + 2.0 * move_s,
            Activity::WeightShift { seconds, .. } => seconds.max(2.0),
            Activity::RelaxedKnee { seconds, .. } => seconds.max(2.4),
            Activity::TurnOnSpot { steps, .. } => steps.max(1) as f64 * 1.2,
            Activity::Slip { .. } => 0.0,
            Activity::Restrap { seconds, .. } => seconds.max(4.0),
        }
    }
}

/// One stretch of the angle track, from its start time to the next one's.
#[derive(Clone, Copy, Debug)]
enum ASeg {
    /// `a + (b − a)·smoothstep7((t − t0)/(t1 − t0))` (held at `b` after `t1`).
    Ease {
        t0: f64,
        t1: f64,
        a: [f64; N_JOINTS],
        b: [f64; N_JOINTS],
    },
    /// From `a0` at rate `v0` (no acceleration) to rest over [t0, t1]: `a0 + v0·T·φ(s)`,
    /// φ = s − s³ + s⁴/2.
    Glide {
        t0: f64,
        t1: f64,
        a0: [f64; N_JOINTS],
        v0: [f64; N_JOINTS],
    },
    /// A landing's absorption from `a0` at rest at t0: the rate ramps up to `v0` over
    /// `ramp` (smoothstep7) and back to 0 over `decay`: `a0 + v0·M(τ)`.
    Absorb {
        t0: f64,
        ramp: f64,
        decay: f64,
        a0: [f64; N_JOINTS],
        v0: [f64; N_JOINTS],
    },
    /// Gait: `base + e(t)·g(phase)`, e ramping in over the first and out over the last
    /// half cycle.
    Gait {
        t0: f64,
        cycle: f64,
        cycles: usize,
        base: [f64; N_JOINTS],
    },
}

type Triple = ([f64; N_JOINTS], [f64; N_JOINTS], [f64; N_JOINTS]);

/// ∫₀ˣ smoothstep7 = 7x⁵ − 14x⁶ + 10x⁷ − 2.5x⁸ on \[0, 1\] (½ at 1).
fn smoothstep7_integral(x: f64) -> f64 {
    let x = x.clamp(0.0, 1.0);
    x.powi(5) * (7.0 - 14.0 * x + 10.0 * x * x - 2.5 * x.powi(3))
}

/// φ(s) = s − s³ + s⁴/2 and its derivatives: φ(0) = 0, φ'(0) = 1, φ''(0) = 0, φ(1) = ½,
/// φ'(1) = φ''(1) = 0.
fn glide(s: f64) -> (f64, f64, f64) {
    let s = s.clamp(0.0, 1.0);
    (
        s - s.powi(3) + 0.5 * s.powi(4),
        1.0 - 3.0 * s * s + 2.0 * s.powi(3),
        -6.0 * s + 6.0 * s * s,
    )
}

/// A periodic bump of phase φ (0..1) centred at `mu`: exp(κ(cos 2π(φ − μ) − 1)), with
/// derivatives in φ.
fn bump(phi: f64, mu: f64, kappa: f64) -> (f64, f64, f64) {
    let w = std::f64::consts::TAU;
    let (s, c) = (w * (phi - mu)).sin_cos();
    let f = (kappa * (c - 1.0)).exp();
    let d = f * (-kappa * w * s);
    let dd = d * (-kappa * w * s) + f * (-kappa * w * w * c);
    (f, d, dd)
}

/// Gait deviations from standing at phase φ (0 = the instrumented foot's touch-down,
/// swing from 0.6), contract angles (rad): the knee's loading bump (10° at 0.12) and swing
/// peak (57° at 0.77); over the flat foot in stance the ankle rocks the hip forward at a
/// constant speed (its horizontal place over the ankle, ≈ (L_s + L_t)·DF − L_t·knee,
/// linear from −0.2 to +0.2 m), in swing a quintic returns it (value, rate and
/// acceleration matched at both ends); the hip keeps the pelvis upright (hip = knee −
/// dorsiflexion + 4°); a little hip adduction in loading.
fn gait_value(phi: f64) -> [f64; N_JOINTS] {
    let (ls, lt) = (0.43, 0.42);
    let knee = |p: f64| (5.0 + 10.0 * bump(p, 0.12, 12.0).0 + 52.0 * bump(p, 0.77, 5.0).0) * DEG;
    let x = 0.2;
    let stance_df = |p: f64| (-x + 2.0 * x * p / 0.6 + lt * knee(p)) / (ls + lt);
    let df = if phi < 0.6 {
        stance_df(phi)
    } else {
        let h = 1e-4;
        let d = |p: f64| {
            let (m, c, q) = (stance_df(p - h), stance_df(p), stance_df(p + h));
            (c, (q - m) / (2.0 * h), (q - 2.0 * c + m) / (h * h))
        };
        let (p0, v0, a0) = d(0.6);
        let (p1, v1, a1) = d(0.0);
        let w = 0.4;
        let s = (phi - 0.6) / w;
        let (s2, s3, s4, s5) = (s * s, s.powi(3), s.powi(4), s.powi(5));
        let h0 = 1.0 - 10.0 * s3 + 15.0 * s4 - 6.0 * s5;
        let h1 = s - 6.0 * s3 + 8.0 * s4 - 3.0 * s5;
        let h2 = 0.5 * (s2 - 3.0 * s3 + 3.0 * s4 - s5);
        let h3 = 10.0 * s3 - 15.0 * s4 + 6.0 * s5;
        let h4 = -4.0 * s3 + 7.0 * s4 - 3.0 * s5;
        let h5 = 0.5 * (s3 - 2.0 * s4 + s5);
        p0 * h0 + w * v0 * h1 + w * w * a0 * h2 + p1 * h3 + w * v1 * h4 + w * w * a1 * h5
    };
    let k = knee(phi);
    let mut a = [0.0; N_JOINTS];
    a[2] = df;
    a[3] = k;
    // in swing the foot pitches toe-down by up to 30° (the hip flexes less than a flat
    // foot would need), back to flat at touch-down
    let pitch = if phi > 0.6 {
        let s = (phi - 0.6) / 0.4;
        30.0 * DEG * 64.0 * (s * (1.0 - s)).powi(3)
    } else {
        0.0
    };
    a[4] = k - df + 4.0 * DEG - pitch;
    a[5] = 5.0 * DEG * bump(phi, 0.12, 8.0).0;
    a[1] = -2.0 * DEG * bump(phi, 0.12, 8.0).0;
    a
}

/// [`gait_value`] with its first and second derivatives in φ (central differences).
fn gait(phi: f64) -> Triple {
    let h = 1e-4;
    let (m, c, p) = (gait_value(phi - h), gait_value(phi), gait_value(phi + h));
    (
        c,
        std::array::from_fn(|i| (p[i] - m[i]) / (2.0 * h)),
        std::array::from_fn(|i| (p[i] - 2.0 * c[i] + m[i]) / (h * h)),
    )
}

impl ASeg {
    fn t0(&self) -> f64 {
        match *self {
            ASeg::Ease { t0, .. }
            | ASeg::Glide { t0, .. }
            | ASeg::Absorb { t0, .. }
            | ASeg::Gait { t0, .. } => t0,
        }
    }

    fn eval(&self, t: f64) -> Triple {
        match *self {
            ASeg::Ease { t0, t1, a, b } => {
                let tt = t1 - t0;
                let (s, sd, sdd) = smoothstep7((t - t0) / tt);
                (
                    std::array::from_fn(|i| a[i] + (b[i] - a[i]) * s),
                    std::array::from_fn(|i| (b[i] - a[i]) * sd / tt),
                    std::array::from_fn(|i| (b[i] - a[i]) * sdd / (tt * tt)),
                )
            }
            ASeg::Glide { t0, t1, a0, v0 } => {
                let tt = t1 - t0;
                let (f, fd, fdd) = glide((t - t0) / tt);
                (
                    std::array::from_fn(|i| a0[i] + v0[i] * tt * f),
                    std::array::from_fn(|i| v0[i] * fd),
                    std::array::from_fn(|i| v0[i] * fdd / tt),
                )
            }
            ASeg::Absorb {
                t0,
                ramp,
                decay,
                a0,
                v0,
            } => {
                let tau = t - t0;
                let (m, md, mdd) = if tau <= 0.0 {
                    (0.0, 0.0, 0.0)
                } else if tau < ramp {
                    let x = tau / ramp;
                    let (s, sd, _) = smoothstep7(x);
                    (ramp * smoothstep7_integral(x), s, sd / ramp)
                } else if tau < ramp + decay {
                    let x = (tau - ramp) / decay;
                    let (s, sd, _) = smoothstep7(x);
                    (
                        0.5 * ramp + (tau - ramp) - decay * smoothstep7_integral(x),
                        1.0 - s,
                        -sd / decay,
                    )
                } else {
                    (0.5 * (ramp + decay), 0.0, 0.0)
                };
                (
                    std::array::from_fn(|i| a0[i] + v0[i] * m),
                    std::array::from_fn(|i| v0[i] * md),
                    std::array::from_fn(|i| v0[i] * mdd),
                )
            }
            ASeg::Gait {
                t0,
                cycle,
                cycles,
                base,
            } => {
                let tau = t - t0;
                let total = cycle * (cycles as f64 + 0.5);
                let ramp = 0.5 * cycle;
                let (e1, e1d, e1dd) = smoothstep7(tau / ramp);
                let (e2, e2d, e2dd) = smoothstep7((total - tau) / ramp);
                let (e, ed, edd) = (
                    e1 * e2,
                    (e1d * e2 - e1 * e2d) / ramp,
                    (e1dd * e2 - 2.0 * e1d * e2d + e1 * e2dd) / (ramp * ramp),
                );
                let phi = (tau / cycle).rem_euclid(1.0);
                let (g, gd, gdd) = gait(phi);
                let (w, ww) = (1.0 / cycle, 1.0 / (cycle * cycle));
                (
                    std::array::from_fn(|i| base[i] + e * g[i]),
                    std::array::from_fn(|i| ed * g[i] + e * gd[i] * w),
                    std::array::from_fn(|i| edd * g[i] + 2.0 * ed * gd[i] * w + e * gdd[i] * ww),
                )
            }
        }
    }
}

/// One stretch of the root's (the foot's) world pose.
#[derive(Clone, Copy, Debug)]
enum RSeg {
    /// At rest.
    Fixed { t0: f64, pose: Pose },
    /// Lifted and carried from `from` to `to` over [t0, t1], `lift` m up at the middle.
    Move {
        t0: f64,
        t1: f64,
        from: Pose,
        to: Pose,
        lift: f64,
    },
    /// The pelvis moves freely from (p0, v0, r0, w0) at t0, falling if `fall`; the foot
    /// follows the chain (root = pelvis ∘ chain⁻¹), corrected by `dp`, `drot` (world)
    /// blended in over [t0, t1] (to put a swinging foot flat on the floor).
    Free {
        t0: f64,
        t1: f64,
        p0: Vector3<f64>,
        v0: Vector3<f64>,
        r0: Matrix3<f64>,
        w0: Vector3<f64>,
        fall: bool,
        dp: Vector3<f64>,
        drot: Vector3<f64>,
        /// If set, the foot keeps this orientation (a flight: the pelvis' position is
        /// ballistic, its orientation the chain's).
        root_r: Option<Matrix3<f64>>,
    },
    /// A landing: from the touch-down velocity `v0` to rest over [t0, t1], velocity
    /// `v0·(1 − smoothstep7)` (the heel pad and sole compressing), orientation kept.
    Land {
        t0: f64,
        t1: f64,
        p0: Vector3<f64>,
        v0: Vector3<f64>,
        r: Matrix3<f64>,
    },
    /// Settling from (p0, v0, r0, w0) to rest at `to` over [t0, t1] (the heel pad and the
    /// sole compressing, the foot rolling flat).
    Settle {
        t0: f64,
        t1: f64,
        p0: Vector3<f64>,
        v0: Vector3<f64>,
        r0: Matrix3<f64>,
        w0: Vector3<f64>,
        to: Pose,
    },
}

impl RSeg {
    fn t0(&self) -> f64 {
        match *self {
            RSeg::Fixed { t0, .. }
            | RSeg::Move { t0, .. }
            | RSeg::Free { t0, .. }
            | RSeg::Land { t0, .. }
            | RSeg::Settle { t0, .. } => t0,
        }
    }
}

fn exp_rot(v: Vector3<f64>) -> Matrix3<f64> {
    Rotation3::from_scaled_axis(v).into_inner()
}

/// The motion of a plan session: angle track, sway, root track.
#[derive(Clone, Debug)]
pub struct PlanMotion {
    segs: Vec<ASeg>,
    roots: Vec<RSeg>,
    sway: [[(f64, f64, f64); 3]; N_JOINTS],
    /// The body (for the chain the free root follows) and the knee.
    body: LegModel,
    knee: KneeCoupling,
    pub(crate) duration: f64,
}

impl AngleSource for PlanMotion {
    fn angles(&self, t: f64) -> Triple {
        let i = self.segs.partition_point(|s| s.t0() <= t).max(1) - 1;
        let (mut a, mut v, mut acc) = self.segs[i].eval(t);
        for (i, waves) in self.sway.iter().enumerate() {
            for &(amp, w, ph) in waves {
                let (sn, cs) = (w * t + ph).sin_cos();
                a[i] += amp * sn;
                v[i] += amp * w * cs;
                acc[i] -= amp * w * w * sn;
            }
        }
        (a, v, acc)
    }
    fn turns(&self) -> bool {
        false
    }
    fn turn_at(&self, _t: f64) -> f64 {
        0.0
    }
}

impl PlanMotion {
    /// The pelvis frame's pose in the root (foot) frame at `t`.
    fn chain_pelvis(&self, t: f64) -> (Matrix3<f64>, Vector3<f64>) {
        let js = statics(&joint_state(&self.body, &self.knee, self, t));
        let c = chain(&self.body, &js);
        (c.pelvis.rotation, c.pelvis.position)
    }

    /// The root's (the instrumented foot's) world pose at `t`.
    pub(crate) fn root_at(&self, t: f64) -> Pose {
        let i = self.roots.partition_point(|s| s.t0() <= t).max(1) - 1;
        match self.roots[i] {
            RSeg::Fixed { pose, .. } => pose,
            RSeg::Move {
                t0,
                t1,
                from,
                to,
                lift,
            } => {
                let s = ((t - t0) / (t1 - t0)).clamp(0.0, 1.0);
                let (e, _, _) = smoothstep7(s);
                let b = 64.0 * (s * (1.0 - s)).powi(3);
                let rel = rotation_vector(&(to.r * from.r.transpose()));
                Pose {
                    r: exp_rot(rel * e) * from.r,
                    p: from.p + (to.p - from.p) * e + Vector3::z() * lift * b,
                }
            }
            RSeg::Free {
                t0,
                t1,
                p0,
                v0,
                r0,
                w0,
                fall,
                dp,
                drot,
                root_r,
            } => {
                let tau = t - t0;
                let g = if fall { 0.5 * GRAVITY * tau * tau } else { 0.0 };
                let p = p0 + v0 * tau - Vector3::z() * g;
                let (rc, pc) = self.chain_pelvis(t);
                let root_r = match root_r {
                    Some(r) => r,
                    None => exp_rot(w0 * tau) * r0 * rc.transpose(),
                };
                let root_p = p - root_r * pc;
                let (e, _, _) = smoothstep7(tau / (t1 - t0));
                Pose {
                    r: exp_rot(drot * e) * root_r,
                    p: root_p + dp * e,
                }
            }
            RSeg::Land { t0, t1, p0, v0, r } => {
                let tt = t1 - t0;
                let s = ((t - t0) / tt).clamp(0.0, 1.0);
                Pose {
                    r,
                    p: p0 + v0 * (tt * (s - smoothstep7_integral(s))),
                }
            }
            RSeg::Settle {
                t0,
                t1,
                p0,
                v0,
                r0,
                w0,
                to,
            } => {
                let tt = t1 - t0;
                let s = ((t - t0) / tt).clamp(0.0, 1.0);
                let (f, _, _) = glide(s);
                let (e, _, _) = smoothstep7(s);
                let dp = to.p - p0 - v0 * (0.5 * tt);
                let drot = rotation_vector(&(to.r * r0.transpose())) - w0 * (0.5 * tt);
                Pose {
                    r: exp_rot(w0 * (tt * f) + drot * e) * r0,
                    // velocity v0·(1 − smoothstep7): no jerk at the touch-down
                    p: p0 + v0 * (tt * (s - smoothstep7_integral(s))) + dp * e,
                }
            }
        }
    }
}

/// After take-off (and a 30-ms glide), the legs take their landing pose over this, s.
pub(crate) const PRE_LANDING_S: f64 = 0.12;

/// Builds a plan's tracks activity by activity.
struct Builder {
    m: PlanMotion,
    t: f64,
    /// Current (held) angles and the standing posture.
    a: [f64; N_JOINTS],
    stand: [f64; N_JOINTS],
    root: Pose,
    phases: Vec<Phase>,
    impacts: Vec<Impact>,
    rng: StdRng,
    medial: f64,
    /// Squat sets so far.
    sets: usize,
    turns: Vec<TurnMark>,
    mount_changes: Vec<MountChange>,
}

/// Angles of a posture: the standing posture plus ankle IR, ankle adduction, dorsiflexion,
/// knee flexion, a pelvis lean (hip flexion = knee − dorsiflexion + lean keeps the
/// pelvis' tilt at `lean`), hip adduction, hip IR (degrees).
fn posture(stand: &[f64; N_JOINTS], d: [f64; 7]) -> [f64; N_JOINTS] {
    let [air, aadd, df, knee, lean, hadd, hir] = d.map(|x| x * DEG);
    let dev = [air, aadd, df, knee, knee - df + lean, hadd, hir];
    std::array::from_fn(|i| stand[i] + dev[i])
}

impl Builder {
    fn ease(&mut self, dur: f64, to: [f64; N_JOINTS]) {
        self.m.segs.push(ASeg::Ease {
            t0: self.t,
            t1: self.t + dur,
            a: self.a,
            b: to,
        });
        self.a = to;
        self.t += dur;
    }

    fn hold(&mut self, dur: f64) {
        let a = self.a;
        self.ease(dur, a);
    }

    fn fixed_root(&mut self, t0: f64) {
        self.m.roots.push(RSeg::Fixed {
            t0,
            pose: self.root,
        });
    }

    fn phase(&mut self, t0: f64, kind: PhaseKind, foot_off: Vec<(f64, f64)>, impacts: Vec<f64>) {
        self.phases.push(Phase {
            t0,
            t1: self.t,
            kind,
            foot_planted: foot_off.is_empty(),
            foot_off,
            impacts,
            set: None,
        });
    }

    fn jitter(&mut self, x: f64, frac: f64) -> f64 {
        x * (1.0 + self.rng.random_range(-frac..frac))
    }

    fn reps(&mut self, kind: PhaseKind, reps: usize, period: f64, peak: impl Fn(f64) -> [f64; 7]) {
        let t0 = self.t;
        for _ in 0..reps {
            let p = self.jitter(period, 0.1);
            let k = self.jitter(1.0, 0.1);
            let bottom = posture(&self.stand, peak(k));
            self.ease(0.5 * p, bottom);
            let stand = self.stand;
            self.ease(0.5 * p, stand);
        }
        self.phase(t0, kind, Vec::new(), Vec::new());
    }

    /// Sits down (phase "sit_to_stand"), with the seat-contact transient.
    fn sit_down(&mut self, move_s: f64, knee: f64, lean: f64) -> f64 {
        let t0 = self.t;
        let df = 0.15 * knee;
        let lean_pose = posture(&self.stand, [0.0, 0.0, df, knee, lean, 0.0, 0.0]);
        let seated = posture(&self.stand, [0.0, 0.0, df, knee, 8.0, 0.0, 0.0]);
        self.ease(0.65 * move_s, lean_pose);
        let contact = self.t;
        self.impacts.push(Impact {
            t: contact,
            weight: [0.1, 0.6, 1.0],
        });
        self.ease(0.35 * move_s, seated);
        self.phase(t0, PhaseKind::SitToStand, Vec::new(), vec![contact]);
        self.t
    }

    fn stand_up(&mut self, move_s: f64, knee: f64, lean: f64) {
        let t0 = self.t;
        let df = 0.15 * knee;
        let lean_pose = posture(&self.stand, [0.0, 0.0, df, knee, lean, 0.0, 0.0]);
        self.ease(0.35 * move_s, lean_pose);
        let stand = self.stand;
        self.ease(0.65 * move_s, stand);
        self.phase(t0, PhaseKind::SitToStand, Vec::new(), Vec::new());
    }

    /// The pelvis' world pose, velocity and angular velocity at `t` with the root as it is.
    fn pelvis_state(&self, t: f64) -> (Vector3<f64>, Vector3<f64>, Matrix3<f64>, Vector3<f64>) {
        let at = |t: f64| {
            let (r, p) = self.m.chain_pelvis(t);
            self.root.then(&r, &p)
        };
        let h = 1e-4;
        let ((r, p), (rp, pp), (rm, pm)) = (at(t), at(t + h), at(t - h));
        let wm = ((rp - rm) / (2.0 * h)) * r.transpose();
        let w = Vector3::new(
            wm[(2, 1)] - wm[(1, 2)],
            wm[(0, 2)] - wm[(2, 0)],
            wm[(1, 0)] - wm[(0, 1)],
        ) * 0.5;
        (p, (pp - pm) / (2.0 * h), r, w)
    }

    /// The root's pose, velocity and angular velocity (world) at `t` from the track so far.
    fn root_state(&self, t: f64) -> (Pose, Vector3<f64>, Vector3<f64>) {
        let h = 1e-4;
        let (a, b, c) = (
            self.m.root_at(t),
            self.m.root_at(t + h),
            self.m.root_at(t - h),
        );
        let wm = ((b.r - c.r) / (2.0 * h)) * a.r.transpose();
        let w = Vector3::new(
            wm[(2, 1)] - wm[(1, 2)],
            wm[(0, 2)] - wm[(2, 0)],
            wm[(1, 0)] - wm[(0, 1)],
        ) * 0.5;
        (a, (b.p - c.p) / (2.0 * h), w)
    }

    /// The heading-only, floor-level version of a pose at height `floor`.
    fn flat(pose: &Pose, floor: f64) -> Pose {
        let x = pose.r * Vector3::x();
        let yaw = x.y.atan2(x.x);
        Pose {
            r: Rotation3::from_axis_angle(&Vector3::z_axis(), yaw).into_inner(),
            p: Vector3::new(pose.p.x, pose.p.y, floor),
        }
    }

    /// A flight from `t_off` (the angle track must already cover it, holding the legs'
    /// pose from shortly after take-off): the hip centre falls freely from its state then,
    /// the foot keeps its orientation and follows the chain until its sole reaches `floor`
    /// (the foot frame `v·settle/2` above it, what the heel pad then compresses), then
    /// decelerates over `settle` s (velocity `v·(1 − smoothstep7)`) to rest at `floor`.
    /// Returns (touch-down, at rest, the foot's velocity at touch-down).
    fn flight(&mut self, t_off: f64, floor: f64, settle: f64) -> (f64, f64, Vector3<f64>) {
        let (p0, v0, r0, w0) = self.pelvis_state(t_off);
        let free = RSeg::Free {
            t0: t_off,
            t1: t_off + 10.0,
            p0,
            v0,
            r0,
            w0,
            fall: true,
            dp: Vector3::zeros(),
            drot: Vector3::zeros(),
            root_r: Some(self.root.r),
        };
        self.m.roots.push(free);
        let mut target = floor;
        let mut td = t_off;
        for _ in 0..3 {
            // touch-down: the sole back at the floor, after the foot has left it
            let z = |b: &Builder, t: f64| b.m.root_at(t).p.z - target;
            let mut lo = t_off + 0.05;
            while z(self, lo) <= 0.0 && lo < t_off + 0.3 {
                lo += 0.01;
            }
            let mut hi = lo;
            while z(self, hi) > 0.0 && hi < t_off + 3.0 {
                hi += 0.01;
            }
            for _ in 0..60 {
                let mid = 0.5 * (lo + hi);
                if z(self, mid) > 0.0 {
                    lo = mid;
                } else {
                    hi = mid;
                }
            }
            td = hi;
            let (_, v, _) = self.root_state(td);
            target = floor - v.z.min(0.0) * 0.5 * settle;
        }
        let (pose, v, _) = self.root_state(td);
        self.m.roots.push(RSeg::Land {
            t0: td,
            t1: td + settle,
            p0: pose.p,
            v0: v,
            r: pose.r,
        });
        self.root = Pose {
            r: pose.r,
            p: pose.p + v * (0.5 * settle),
        };
        self.fixed_root(td + settle);
        (td, td + settle, v)
    }

    /// The hip centre's height above the foot for contract angles `a`, m.
    fn hip_height(&self, a: &[f64; N_JOINTS]) -> f64 {
        let mut js = imupose_model::kinematics::JointState::from_anatomical(
            a,
            &[0.0; N_JOINTS],
            &[0.0; N_JOINTS],
        );
        js.knee2 = self.m.knee.at(a[3]);
        chain(&self.m.body, &js).pelvis.position.z
    }

    /// A jump (or hop, or drop) from standing: countermovement to `crouch` degrees of knee,
    /// take-off half way through the extension (at its fastest), the legs holding their
    /// pose in the air, landing: the knee (with the ankle and hip) starts flexing at
    /// touch-down, ramping up over the heel pad's compression to the rate that carries the
    /// hip centre down at its falling speed (so the pelvis decelerates through the
    /// absorption, not at the impact), flexing `land` degrees further, back to standing.
    #[allow(clippy::too_many_arguments)]
    fn jump(
        &mut self,
        crouch: f64,
        land: f64,
        lean: f64,
        push_s: f64,
        drop: f64,
        hadd: f64,
    ) -> (f64, f64, f64) {
        let ext = 0.5 * crouch;
        let crouch_pose = posture(
            &self.stand,
            [0.0, 0.0, 0.4 * crouch, crouch, lean, hadd, 0.0],
        );
        let ext_pose = posture(&self.stand, [0.0, 0.0, 0.4 * ext, ext, lean, hadd, 0.0]);
        self.ease(0.8, crouch_pose);
        // push: towards the extension's mirror image, leaving the floor half way (fastest)
        let over: [f64; N_JOINTS] =
            std::array::from_fn(|i| crouch_pose[i] + 2.0 * (ext_pose[i] - crouch_pose[i]));
        let t_push = self.t;
        self.m.segs.push(ASeg::Ease {
            t0: t_push,
            t1: t_push + push_s,
            a: crouch_pose,
            b: over,
        });
        let t_off = t_push + 0.5 * push_s;
        let (a0, v0, _) = self.m.segs.last().unwrap().eval(t_off);
        let glide_s = 0.03;
        self.m.segs.push(ASeg::Glide {
            t0: t_off,
            t1: t_off + glide_s,
            a0,
            v0,
        });
        self.a = std::array::from_fn(|i| a0[i] + 0.5 * v0[i] * glide_s);
        self.t = t_off + glide_s;
        // in the air the legs get ready to land: knee 30°, then hold
        let air = posture(&self.stand, [0.0, 0.0, 15.0, 30.0, lean, hadd, 0.0]);
        self.ease(PRE_LANDING_S, air);
        self.hold(10.0);
        let floor = self.root.p.z - drop;
        let settle = 0.025;
        let (td, rest, v) = self.flight(t_off, floor, settle);
        // the absorption: dorsiflexion and hip flexion half the knee's, which lowers the hip
        // centre straight down over the foot (shank and thigh about as long)
        let dir: [f64; N_JOINTS] = [0.0, 0.0, 0.5, 1.0, 0.5, 0.0, 0.0];
        let eps = 1e-4;
        let shifted = |e: f64| std::array::from_fn(|i| air[i] + e * dir[i]);
        let dz = (self.hip_height(&shifted(eps)) - self.hip_height(&shifted(-eps))) / (2.0 * eps);
        let rate = if dz < -1e-3 {
            (v.z / dz).clamp(0.5, 25.0)
        } else {
            3.0
        };
        let flex = (land * DEG).max(0.2);
        let decay = (2.0 * flex / rate - settle).max(0.08);
        self.m.segs.push(ASeg::Absorb {
            t0: td,
            ramp: settle,
            decay,
            a0: air,
            v0: dir.map(|d| d * rate),
        });
        let end_t = td + settle + decay;
        let m = 0.5 * (settle + decay);
        self.a = std::array::from_fn(|i| air[i] + dir[i] * rate * m);
        self.t = end_t;
        self.hold(0.15);
        let stand = self.stand;
        self.ease(1.2, stand);
        self.impacts.push(Impact {
            t: td,
            weight: [1.0, 0.8, 0.6],
        });
        (t_off, td, rest)
    }
}

impl SimSession {
    /// A session made of `plan`'s activities, on the body and sensors of
    /// [`SimSession::generate`]`(cfg)` (same seed, same measures, placement and knee; the
    /// motion, its timing and the sampling are the plan's own, from streams of their own),
    /// with every effect of `cfg` (sensor errors, sway, soft tissue, realism). The
    /// instrumented foot stands at the world origin at the start; out-of-model activities
    /// move it. [`SimSession::annotations`] lists the phases with their kind, whether the
    /// foot stays planted and the exact foot-off/foot-on times; the truth covers every
    /// frame on the 200 Hz grid. Deterministic per `cfg`.
    pub fn generate_plan(cfg: &SimConfig, plan: &[Activity]) -> SimSession {
        let mut rng = StdRng::seed_from_u64(cfg.seed);
        let (measures, model) = Self::draw_body(&mut rng, cfg);
        let body = super::realism::body_of(&model, &cfg.realism);
        let mut prng = StdRng::seed_from_u64(cfg.seed ^ 0x706c_616e_5f5f_5f31);
        let stand: [f64; N_JOINTS] = std::array::from_fn(|i| {
            let x = normal(&mut prng, cfg.standing_offset_sd);
            if cfg.standing_offset_on[i] { x } else { 0.0 }
        });
        let share = [0.0, 0.5, 1.0, 0.0, 0.5, 0.3, 0.0];
        let sway = std::array::from_fn(|i| {
            std::array::from_fn(|_| {
                (
                    cfg.postural_sway * share[i] / 1.5f64.sqrt(),
                    std::f64::consts::TAU * prng.random_range(0.1..0.8),
                    prng.random_range(0.0..std::f64::consts::TAU),
                )
            })
        });
        let mut b = Builder {
            m: PlanMotion {
                segs: Vec::new(),
                roots: vec![RSeg::Fixed {
                    t0: f64::NEG_INFINITY,
                    pose: Pose::IDENTITY,
                }],
                sway,
                body,
                knee: cfg.knee,
                duration: 0.0,
            },
            t: 0.0,
            a: stand,
            stand,
            root: Pose::IDENTITY,
            phases: Vec::new(),
            impacts: Vec::new(),
            rng: prng,
            medial: cfg.side.medial_sign(),
            sets: 0,
            turns: Vec::new(),
            mount_changes: Vec::new(),
        };
        for act in plan {
            b.activity(act);
        }
        b.hold(0.5);
        let duration = b.t;
        b.m.duration = duration;
        if let Some(last) = b.phases.last_mut() {
            last.t1 = duration;
        }
        let plan_motion = b.m;
        b.mount_changes.sort_by(|x, y| x.t0.total_cmp(&y.t0));
        let annotations = Annotations {
            phases: b.phases,
            turns: b.turns,
            mount_changes: b.mount_changes,
        };

        let mut errors: [ErrorState; 3] = std::array::from_fn(|k| {
            let mut e = draw_errors(&mut rng, &cfg.errors);
            if !cfg.accel_bias_on[k] {
                e.accel_bias = Vector3::zeros();
            }
            e
        });
        let table_rotation =
            Rotation3::from_axis_angle(&Vector3::z_axis(), super::uniform(&mut rng, 20.0 * DEG))
                .into_inner();
        let calibration = Self::calibration_recording(
            &mut rng,
            cfg,
            &model,
            &joint_state(&model, &cfg.knee, &plan_motion, 0.0),
            &table_rotation,
            &mut errors,
        );
        let mut real = Realizer::new(cfg, b.impacts);
        real.mount_changes = annotations.mount_changes.clone();
        let mut recording = Vec::new();
        let mut compasses = crate::magnetic::Compasses::new(&cfg.mag, cfg.seed);
        for (k, err) in errors.iter_mut().enumerate() {
            let times = sample_times(&mut rng, cfg, duration);
            let lost = cfg.dropouts.windows(cfg.seed, k, duration);
            let mut last = 0.0;
            for &t in &times {
                let pose = |t: f64| {
                    real.sensor_pose(cfg, &body, &plan_motion, &plan_motion.root_at(t), k, t)
                };
                let (gyro, accel) = signals_of_pose(pose, t);
                let (g, a) = corrupt(&mut rng, &cfg.errors, err, t - last, 90.0, gyro, accel);
                last = t;
                let mag = if cfg.mag.on {
                    let (r, p) = pose(t);
                    compasses.read(k, &r, &p)
                } else {
                    None
                };
                // (drawn and corrupted as if sent, so that every other draw is the same)
                if lost.iter().any(|&(a, b)| (a..b).contains(&t)) {
                    continue;
                }
                recording.push(ImuSample {
                    sensor: SensorId::ALL[k],
                    time_s: t,
                    gyro: g.into(),
                    accel: a.into(),
                    mag,
                });
            }
        }
        recording.sort_by(|a, b| a.time_s.total_cmp(&b.time_s));
        let steps = (duration / 0.005).floor() as usize;
        let truth = (0..=steps)
            .map(|i| {
                let t = i as f64 * 0.005;
                (t, truth_angles(&model, &cfg.knee, &plan_motion, t))
            })
            .collect();
        SimSession {
            config: *cfg,
            measures,
            model,
            knee: cfg.knee,
            recording,
            calibration,
            table_rotation,
            truth,
            body,
            annotations,
            motion: super::Motion::still(),
            plan: Some(Box::new(plan_motion)),
            real,
        }
    }

    /// The world pose of the instrumented foot (the chain's root: `R_W←foot` and the ankle
    /// centre, m) at `t` (s): the identity throughout the squat sessions and while a plan's
    /// foot stands where it started.
    pub fn root_at(&self, t: f64) -> Pose {
        match &self.plan {
            Some(p) => p.root_at(t),
            None => Pose::IDENTITY,
        }
    }

    /// The exact (error-free) gyro (rad/s) and specific force (m/s²) of sensor `k`
    /// (0 tibia, 1 thigh, 2 back) at `t` (s), soft tissue and realism included: what the
    /// recording's samples are made of before the sensor errors.
    pub fn exact_signals(&self, k: usize, t: f64) -> (Vector3<f64>, Vector3<f64>) {
        let (cfg, real) = (&self.config, &self.real);
        match &self.plan {
            Some(p) => signals_of_pose(
                |t| real.sensor_pose(cfg, &self.body, &**p, &p.root_at(t), k, t),
                t,
            ),
            None => signals_of_pose(
                |t| real.sensor_pose(cfg, &self.body, &self.motion, &Pose::IDENTITY, k, t),
                t,
            ),
        }
    }
}

impl Builder {
    fn activity(&mut self, act: &Activity) {
        let t0 = self.t;
        match *act {
            Activity::Standing { seconds } => {
                self.hold(seconds);
                self.phase(t0, PhaseKind::Standing, Vec::new(), Vec::new());
            }
            Activity::Squat {
                reps,
                period_s,
                knee_deg,
                single_leg,
            } => {
                let (hadd, hir, aadd, air) = (
                    self.rng.random_range(5.0..10.0),
                    self.rng.random_range(3.0..8.0),
                    self.rng.random_range(3.0..6.0),
                    self.rng.random_range(2.0..5.0),
                );
                self.reps(PhaseKind::Squat, reps, period_s, |k| {
                    let knee = knee_deg * k;
                    if single_leg {
                        [
                            air * k,
                            aadd * k,
                            0.33 * knee,
                            knee,
                            10.0 * k,
                            hadd * k,
                            hir * k,
                        ]
                    } else {
                        [0.0, 0.0, 0.36 * knee, knee, 25.0 * k, -k, k]
                    }
                });
                if let Some(last) = self.phases.last_mut() {
                    last.set = Some(self.sets);
                }
                self.sets += 1;
            }
            Activity::Lunge {
                reps,
                period_s,
                knee_deg,
            } => self.reps(PhaseKind::Lunge, reps, period_s, |k| {
                let knee = knee_deg * k;
                [
                    1.0 * k,
                    1.0 * k,
                    0.3 * knee,
                    knee,
                    4.0 * k,
                    2.0 * k,
                    2.0 * k,
                ]
            }),
            Activity::StepDown {
                reps,
                period_s,
                knee_deg,
            } => self.reps(PhaseKind::StepDown, reps, period_s, |k| {
                let knee = knee_deg * k;
                [
                    2.0 * k,
                    4.0 * k,
                    0.38 * knee,
                    knee,
                    12.0 * k,
                    8.0 * k,
                    4.0 * k,
                ]
            }),
            Activity::SitToStand {
                reps,
                move_s,
                sit_s,
                knee_deg,
                lean_deg,
            } => {
                for _ in 0..reps {
                    let (m, k, l) = (
                        self.jitter(move_s, 0.1),
                        self.jitter(knee_deg, 0.05),
                        self.jitter(lean_deg, 0.1),
                    );
                    self.sit_down(m, k, l);
                    self.hold(sit_s);
                    // (the seated pause belongs to the sit-to-stand)
                    let last = self.phases.last_mut().unwrap();
                    last.t1 = self.t;
                    self.stand_up(m, k, l);
                }
                // one phase for the whole set
                let mut impacts = Vec::new();
                while self.phases.last().is_some_and(|p| p.t0 >= t0) {
                    impacts.extend(self.phases.pop().unwrap().impacts);
                }
                impacts.reverse();
                self.phase(t0, PhaseKind::SitToStand, Vec::new(), impacts);
            }
            Activity::Sitting { seconds } => {
                let (k, l) = (self.jitter(85.0, 0.05), self.jitter(40.0, 0.1));
                self.sit_down(1.6, k, l);
                let ts = self.t;
                self.hold(seconds);
                self.phase(ts, PhaseKind::Sitting, Vec::new(), Vec::new());
                self.stand_up(1.6, k, l);
            }
            Activity::Walk { cycles, cycle_s } => self.walk(cycles, cycle_s),
            Activity::Step {
                forward_m,
                medial_m,
                turn_out_deg,
                seconds,
            } => self.step(
                forward_m,
                medial_m,
                turn_out_deg,
                seconds,
                PhaseKind::Stepping,
            ),
            Activity::Stumble => {
                self.step(0.12, 0.0, 0.0, 0.25, PhaseKind::Stumble);
            }
            Activity::Jump {
                crouch_knee_deg,
                drop_m,
            } => {
                let kind = if drop_m > 0.0 {
                    PhaseKind::DropLanding
                } else {
                    PhaseKind::Jump
                };
                let land = self.jitter(if drop_m > 0.0 { 70.0 } else { 55.0 }, 0.15);
                let (t_off, td, rest) = self.jump(crouch_knee_deg, land, 15.0, 0.3, drop_m, 0.0);
                self.phase(t0, kind, vec![(t_off, rest)], vec![td]);
            }
            Activity::Turn {
                deg,
                hold_s,
                move_s,
                hip_share,
            } => {
                let (turned, pelvis) = self.turned_posture(deg, hip_share);
                let stand = self.stand;
                self.ease(move_s, turned);
                let hold_from = self.t;
                self.hold(hold_s);
                let hold_to = self.t;
                self.ease(move_s, stand);
                self.turns.push(TurnMark {
                    t0,
                    hold_from,
                    hold_to,
                    t1: self.t,
                    hip_ir_deg: (turned[6] - stand[6]) / DEG,
                    ankle_ir_deg: (turned[0] - stand[0]) / DEG,
                    pelvis_deg: pelvis / DEG,
                });
                self.phase(t0, PhaseKind::Turned, Vec::new(), Vec::new());
            }
            Activity::WeightShift {
                deg,
                ap_deg,
                seconds,
            } => {
                let stand = self.stand;
                let mut shifted = posture(&stand, [0.0, deg, ap_deg, 0.0, 0.0, 0.0, 0.0]);
                shifted[5] = self.level_pelvis(&shifted, self.pelvis_roll(&stand));
                let hold = (seconds - 2.0).max(0.0);
                self.ease(1.0, shifted);
                self.hold(hold);
                self.ease(1.0, stand);
                self.phase(t0, PhaseKind::WeightShift, Vec::new(), Vec::new());
            }
            Activity::RelaxedKnee { knee_deg, seconds } => {
                let stand = self.stand;
                let relaxed = posture(
                    &stand,
                    [
                        0.0,
                        0.0,
                        0.35 * knee_deg,
                        knee_deg,
                        0.0,
                        -0.2 * knee_deg,
                        0.0,
                    ],
                );
                let hold = (seconds - 2.4).max(0.0);
                self.ease(1.2, relaxed);
                self.hold(hold);
                self.ease(1.2, stand);
                self.phase(t0, PhaseKind::RelaxedKnee, Vec::new(), Vec::new());
            }
            Activity::TurnOnSpot { deg, steps } => {
                let steps = steps.max(1);
                let mut offs = Vec::new();
                for _ in 0..steps {
                    let (turned, _) = self.turned_posture(deg / steps as f64, 0.75);
                    self.ease(0.45, turned);
                    let stand = self.stand;
                    offs.push(self.lift_and_place(stand, 0.7));
                }
                self.phase(t0, PhaseKind::Turning, offs, Vec::new());
            }
            Activity::Slip {
                sensor,
                heading_deg,
                tilt_deg,
                after_s,
                over_s,
            } => {
                let a = self.t + after_s.max(0.0);
                self.mount_changes.push(MountChange {
                    sensor,
                    kind: MountChangeKind::Slip,
                    t0: a,
                    t1: a + over_s.max(0.05),
                    rotation: [tilt_deg[0] * DEG, tilt_deg[1] * DEG, heading_deg * DEG],
                });
            }
            Activity::Restrap {
                sensor,
                heading_deg,
                tilt_deg,
                seconds,
            } => {
                let seconds = seconds.max(4.0);
                self.mount_changes.push(MountChange {
                    sensor,
                    kind: MountChangeKind::Restrap,
                    t0: t0 + 1.0,
                    t1: t0 + 1.0 + (seconds - 2.0).min(3.0),
                    rotation: [tilt_deg[0] * DEG, tilt_deg[1] * DEG, heading_deg * DEG],
                });
                self.hold(seconds);
                self.phase(t0, PhaseKind::Restrap, Vec::new(), Vec::new());
            }
            Activity::Hop { hops } => {
                let mut offs = Vec::new();
                let mut tds = Vec::new();
                for _ in 0..hops {
                    let land = self.jitter(40.0, 0.15);
                    let (t_off, td, rest) = self.jump(60.0, land, 10.0, 0.3, 0.0, 4.0);
                    offs.push((t_off, rest));
                    tds.push(td);
                }
                self.phase(t0, PhaseKind::Hop, offs, tds);
            }
        }
    }

    /// Lifts the instrumented foot and puts it down `forward` m ahead, `medial` m towards
    /// the other foot, turned out by `turn_out` degrees, over `dur` s; the new standing
    /// posture keeps the pelvis where it was (hip and ankle take up the foot's new place).
    fn step(&mut self, forward: f64, medial: f64, turn_out: f64, dur: f64, kind: PhaseKind) {
        let t0 = self.t;
        let leg = 0.9;
        let (fa, ma) = ((forward / leg).atan(), (medial / leg).atan());
        let mut new_stand = self.stand;
        new_stand[0] += turn_out * DEG;
        new_stand[1] -= ma;
        new_stand[2] -= fa;
        new_stand[4] += fa;
        new_stand[5] += ma;
        // the foot's new place in the world
        let yaw = -self.medial * turn_out * DEG;
        let to = Pose {
            r: Rotation3::from_axis_angle(&Vector3::z_axis(), yaw).into_inner() * self.root.r,
            p: self.root.p + self.root.r * Vector3::new(forward, self.medial * medial, 0.0),
        };
        // the swing: knee and hip flex half way
        let lift = if kind == PhaseKind::Stumble {
            0.02
        } else {
            0.05
        };
        let swing_pose = {
            let base = std::array::from_fn(|i| 0.5 * (self.stand[i] + new_stand[i]));
            let k = if kind == PhaseKind::Stumble {
                20.0
            } else {
                35.0
            };
            let lean = if kind == PhaseKind::Stumble {
                15.0
            } else {
                0.0
            };
            posture(&base, [0.0, 0.0, -5.0, k, lean, 0.0, 0.0])
        };
        if kind != PhaseKind::Stumble {
            let off = self.lift_and_place(new_stand, dur);
            self.phase(t0, kind, vec![off], Vec::new());
            return;
        }
        // the foot jerked along its own path, the body following it
        self.m.roots.push(RSeg::Move {
            t0,
            t1: t0 + dur,
            from: self.root,
            to,
            lift,
        });
        self.root = to;
        self.fixed_root(t0 + dur);
        self.ease(0.5 * dur, swing_pose);
        self.stand = new_stand;
        self.ease(0.6, new_stand);
        self.impacts.push(Impact {
            t: t0 + dur,
            weight: [0.6, 0.4, 0.3],
        });
        self.phase(t0, kind, vec![(t0, t0 + dur)], vec![t0 + dur]);
    }

    /// The pelvis stays where it is; the leg lifts the foot (knee 40°, hip 15°, the foot
    /// pitching toe-down), carries it and puts it down flat in the posture `new_stand`
    /// (the new standing posture), over `dur` s, then 50 ms of settling. Returns the
    /// foot-off interval.
    fn lift_and_place(&mut self, new_stand: [f64; N_JOINTS], dur: f64) -> (f64, f64) {
        let t0 = self.t;
        let base: [f64; N_JOINTS] = std::array::from_fn(|i| 0.5 * (self.stand[i] + new_stand[i]));
        let swing = posture(&base, [0.0, 0.0, 0.0, 40.0, -25.0, 0.0, 0.0]);
        self.ease(0.5 * dur, swing);
        self.stand = new_stand;
        self.ease(0.5 * dur, new_stand);
        let settle = 0.05;
        let t1 = t0 + dur;
        let (p0, v0, r0, w0) = self.pelvis_state(t0);
        let mut seg = RSeg::Free {
            t0,
            t1,
            p0,
            v0,
            r0,
            w0,
            fall: false,
            dp: Vector3::zeros(),
            drot: Vector3::zeros(),
            root_r: None,
        };
        self.m.roots.push(seg);
        let at = self.m.root_at(t1);
        let target = Builder::flat(&at, self.root.p.z);
        if let RSeg::Free { dp, drot, .. } = &mut seg {
            *dp = target.p - at.p;
            *drot = rotation_vector(&(target.r * at.r.transpose()));
        }
        *self.m.roots.last_mut().unwrap() = seg;
        let (pose, v, w) = self.root_state(t1);
        let rest = Builder::flat(
            &Pose {
                r: pose.r,
                p: pose.p + v * (0.5 * settle),
            },
            self.root.p.z,
        );
        self.m.roots.push(RSeg::Settle {
            t0: t1,
            t1: t1 + settle,
            p0: pose.p,
            v0: v,
            r0: pose.r,
            w0: w,
            to: rest,
        });
        self.root = rest;
        self.fixed_root(t1 + settle);
        self.hold(settle);
        (t0, t1 + settle)
    }

    /// The posture `self.stand` turned over the planted foot by `deg` of contract hip
    /// internal rotation plus ankle rotation (`hip_share` of it at the hip), the ankle's
    /// part in the sense that turns the pelvis the same way, and the pelvis' heading
    /// change (rad) it makes (the ideal-hinge chain's, which the hip's counter-rotation
    /// keeps, `joint_state`).
    fn turned_posture(&self, deg: f64, hip_share: f64) -> ([f64; N_JOINTS], f64) {
        let stand = self.stand;
        let heading = |a: &[f64; N_JOINTS]| self.pelvis_heading(a);
        let h0 = heading(&stand);
        let slope = |i: usize| {
            let (mut p, mut m) = (stand, stand);
            p[i] += 1e-4;
            m[i] -= 1e-4;
            (heading(&p) - heading(&m)) / 2e-4
        };
        let (dh, da) = (slope(6), slope(0));
        let mut turned = stand;
        turned[6] += hip_share * deg * DEG;
        // the ankle's part turns the pelvis in the hip's sense
        turned[0] += (1.0 - hip_share) * deg * DEG * (dh.signum() * da.signum());
        let d = heading(&turned) - h0;
        (
            turned,
            (d + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI,
        )
    }

    /// The pelvis' heading (rad) for contract angles `a` on the ideal-hinge chain.
    fn pelvis_heading(&self, a: &[f64; N_JOINTS]) -> f64 {
        let js = imupose_model::kinematics::JointState::from_anatomical(
            a,
            &[0.0; N_JOINTS],
            &[0.0; N_JOINTS],
        );
        let ideal = LegModel {
            knee_axis: Vector3::y(),
            ..self.m.body
        };
        imupose_model::kinematics::pelvis_heading(&chain(&ideal, &js).pelvis)
    }

    /// The pelvis' lateral tilt (rad: the vertical component of its medio-lateral axis)
    /// for contract angles `a`.
    fn pelvis_roll(&self, a: &[f64; N_JOINTS]) -> f64 {
        let mut js = imupose_model::kinematics::JointState::from_anatomical(
            a,
            &[0.0; N_JOINTS],
            &[0.0; N_JOINTS],
        );
        js.knee2 = self.m.knee.at(a[3]);
        (chain(&self.m.body, &js).pelvis.rotation * Vector3::y())
            .z
            .asin()
    }

    /// The hip adduction (rad) that gives posture `a` the pelvis tilt `target`.
    fn level_pelvis(&self, a: &[f64; N_JOINTS], target: f64) -> f64 {
        let mut x = *a;
        for _ in 0..4 {
            let f = self.pelvis_roll(&x) - target;
            let (mut p, mut m) = (x, x);
            p[5] += 1e-5;
            m[5] -= 1e-5;
            let df = (self.pelvis_roll(&p) - self.pelvis_roll(&m)) / 2e-5;
            if df.abs() < 1e-9 {
                break;
            }
            x[5] -= f / df;
        }
        x[5]
    }

    /// Gait cycles: the foot flat in stance (60 %), swinging (40 %) with the pelvis gliding
    /// at its toe-off velocity and the foot following the chain, put flat on the floor at
    /// touch-down and settling over 70 ms (the heel-strike transient).
    fn walk(&mut self, cycles: usize, cycle: f64) {
        let t0 = self.t;
        let base = self.stand;
        self.m.segs.push(ASeg::Gait {
            t0,
            cycle,
            cycles,
            base,
        });
        let total = cycle * (cycles as f64 + 0.5);
        let settle = 0.07;
        let mut offs = Vec::new();
        let mut impacts = Vec::new();
        for c in 0..cycles {
            // the gait's phase 0 is at t0: swing from 0.6 to 1.0 of each cycle
            let (t_off, t_td) = (t0 + cycle * (c as f64 + 0.6), t0 + cycle * (c as f64 + 1.0));
            let (p0, v0, r0, w0) = self.pelvis_state(t_off);
            // where the foot would be at touch-down following the chain: make it flat and on
            // the floor
            let mut seg = RSeg::Free {
                t0: t_off,
                t1: t_td,
                p0,
                v0,
                r0,
                w0,
                fall: false,
                dp: Vector3::zeros(),
                drot: Vector3::zeros(),
                root_r: None,
            };
            self.m.roots.push(seg);
            let at = self.m.root_at(t_td);
            let mut floor = self.root.p.z;
            for _ in 0..2 {
                let target = Builder::flat(&at, floor);
                if let RSeg::Free { dp, drot, .. } = &mut seg {
                    *dp = target.p - at.p;
                    *drot = rotation_vector(&(target.r * at.r.transpose()));
                }
                *self.m.roots.last_mut().unwrap() = seg;
                // the sole touches down with the foot frame above the floor by what the heel
                // pad then compresses
                let (_, v, _) = self.root_state(t_td);
                floor = self.root.p.z - v.z.min(0.0) * 0.5 * settle;
            }
            let (pose, v, w) = self.root_state(t_td);
            let rest = Builder::flat(
                &Pose {
                    r: pose.r,
                    p: pose.p + v * (0.5 * settle),
                },
                pose.p.z + v.z * 0.5 * settle,
            );
            self.m.roots.push(RSeg::Settle {
                t0: t_td,
                t1: t_td + settle,
                p0: pose.p,
                v0: v,
                r0: pose.r,
                w0: w,
                to: rest,
            });
            self.root = rest;
            self.fixed_root(t_td + settle);
            offs.push((t_off, t_td + settle));
            impacts.push(t_td);
            self.impacts.push(Impact {
                t: t_td,
                weight: [0.5, 0.4, 0.3],
            });
            // the other foot's heel strike half a cycle later
            self.impacts.push(Impact {
                t: t_td - 0.5 * cycle,
                weight: [0.1, 0.3, 0.4],
            });
        }
        // after the gait the standing posture is the walk's base
        self.t = t0 + total;
        self.a = base;
        self.phase(t0, PhaseKind::Walking, offs, impacts);
    }
}
