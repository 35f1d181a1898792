//! The out-of-model detector on realistic bodies (issue 22's targets): squats slow to fast,
//! double-leg squats, sit-to-stands, sitting, lunges and step-downs with the instrumented
//! foot planted stay in the model; walking, stepping, jumps, drop landings, hops and a
//! stumble are flagged within 0.3 s of the foot leaving the floor. Both legs, the realistic
//! family (`SimConfig::realistic`: soft tissue moving with hip and knee, tremor, wobble,
//! impacts), known and nominal placement (`imupose evaluate --activities`).

use imupose_offline::analysis::activities::{KindScore, Mode, evaluate, render};
use imupose_pipeline::RecipeOptions;
use imupose_pipeline::estimator::Detector;

fn check(kinds: &[KindScore], label: &str) {
    eprintln!("{label}\n{}", render(kinds));
    for k in kinds {
        if k.frames == 0 {
            continue;
        }
        let in_model = k.in_model as f64 / k.frames as f64;
        if k.in_model_kind {
            // (standing phases include the seconds after an out-of-model motion, before
            // the quiet standing that ends it.) Issue 22's target: 99 % for every planted
            // exercise. (A seat contact's 17-g spike at the tibia of a realistic body took
            // the sit-to-stand to 77-88 % until each sample's share of the average was
            // capped at twice the limit.)
            let floor = if k.name == "standing" { 0.0 } else { 0.99 };
            assert!(
                in_model >= floor,
                "{label}: {} {in_model:.3} in the model",
                k.name
            );
        } else {
            for d in &k.delays {
                let d = d.unwrap_or_else(|| panic!("{label}: a {} not flagged", k.name));
                assert!(
                    d <= 0.3,
                    "{label}: {} flagged {d:.3} s after foot-off",
                    k.name
                );
            }
            assert!(!k.delays.is_empty(), "{label}: {} has foot-offs", k.name);
        }
    }
}

#[test]
fn planted_exercise_stays_in_the_model_and_foot_offs_are_flagged() {
    let options = RecipeOptions::default();
    check(
        &evaluate(6000..6002, true, Mode::Known, &options),
        "realistic, known",
    );
    check(
        &evaluate(6002..6004, true, Mode::Nominal, &options),
        "realistic, nominal",
    );
}

/// The previous detector (every filter's innovation mean against 0.12) on the same bodies
/// rejects most of the planted exercise: the reason it was replaced.
#[test]
fn the_innovation_detector_rejects_realistic_exercise() {
    let options = RecipeOptions {
        detector: Detector::Innovation,
        ..RecipeOptions::default()
    };
    let kinds = evaluate(6000..6001, true, Mode::Known, &options);
    eprintln!("{}", render(&kinds));
    let sts = kinds.iter().find(|k| k.name == "sit_to_stand").unwrap();
    assert!(
        (sts.in_model as f64) < 0.9 * sts.frames as f64,
        "{} of {}",
        sts.in_model,
        sts.frames
    );
}
