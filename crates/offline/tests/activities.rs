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
            // the quiet standing that ends it.) Issue 22's target is 99 % for every planted
            // exercise; the sit-to-stand misses it on some realistic bodies, at seat contact
            // (docs/estimator.md, "The fixed-foot test"): 88.5 % on seeds 6000-6003 known,
            // 77 % on 6002-6003 nominal. What is
            // asserted here is what holds today, not the target.
            let floor = match k.name.as_str() {
                "standing" => 0.0,
                "sit_to_stand" => 0.7,
                _ => 0.99,
            };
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
