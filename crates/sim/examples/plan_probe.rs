// scratch (not committed): probe a plan session
use imupose_model::kinematics::Side;
use imupose_sim::{Plans, SensorErrors, SimConfig, SimSession};
fn main() {
    let cfg = SimConfig {
        errors: SensorErrors::IDEAL,
        soft_tissue: [0.0; 3],
        ..SimConfig::family(5002, Side::Right)
    };
    let s = SimSession::generate_plan(&cfg, &Plans::out_of_model());
    for p in s
        .annotations
        .phases
        .iter()
        .filter(|p| p.kind.name() == "walking")
    {
        for &(off, on) in &p.foot_off {
            let td = on - 0.04;
            let v = |t: f64| (s.root_at(t + 1e-4).p - s.root_at(t - 1e-4).p) / 2e-4;
            println!(
                "walk off {off:.3} td {td:.3} foot v before td {:.3?} max swing speed {:.2}",
                v(td - 2e-4).as_slice(),
                (0..100)
                    .map(|i| v(off + (td - off) * i as f64 / 100.0).norm())
                    .fold(0.0, f64::max)
            );
        }
    }
    for p in &s.annotations.phases {
        let mut peak = [0.0f64; 3];
        let mut gpk = [0.0f64; 3];
        let mut pt = 0.0;
        let n = ((p.t1 - p.t0) / 0.002) as usize;
        for i in 0..n {
            let t = p.t0 + i as f64 * 0.002;
            for k in 0..3 {
                let (g, a) = s.exact_signals(k, t);
                if a.norm() > peak[k] {
                    peak[k] = a.norm();
                    if k == 2 {
                        pt = t;
                    }
                }
                gpk[k] = gpk[k].max(g.norm());
            }
        }
        let r0 = s.root_at(p.t0).p;
        let r1 = s.root_at(p.t1).p;
        println!(
            "{:12} {:6.2}-{:6.2} offs {:?} imp {:?} accel peak {:.1?} gyro peak {:.1?} root {:.2?} -> {:.2?} back peak at {pt:.3}",
            p.kind.name(),
            p.t0,
            p.t1,
            p.foot_off
                .iter()
                .map(|(a, b)| (format!("{a:.3}"), format!("{b:.3}")))
                .collect::<Vec<_>>(),
            p.impacts
                .iter()
                .map(|x| format!("{x:.3}"))
                .collect::<Vec<_>>(),
            peak,
            gpk,
            r0.as_slice(),
            r1.as_slice()
        );
    }
}
