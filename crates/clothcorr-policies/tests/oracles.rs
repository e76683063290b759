//! The oracles on a few real fold-aligned cases: replay reaches the goal (the simulator is
//! deterministic), the flow oracle beats random by a wide margin, random is seeded.

use clothcorr_policies::config::resolve;
use clothcorr_policies::make_policy;
use clothcorr_sim::{SimParams, TowelParams};
use clothcorr_tasks::{EpisodeOptions, SuiteSpec, evaluate, generate_suite, suite_spec};

#[test]
fn oracles_on_fold_aligned() {
    let spec = SuiteSpec { count: 3, ..*suite_spec("fold-aligned").unwrap() };
    let suite =
        generate_suite(&spec, &TowelParams::default(), &SimParams::default(), None).unwrap();
    let options = EpisodeOptions::default();
    let run = |name: &str| {
        let config = resolve(name, &[]).unwrap().config;
        evaluate(&suite, &|| make_policy(&config), &options, None).unwrap()
    };

    let replay = run("oracle-replay");
    for c in &replay.cases {
        assert!(
            c.particle_distance_mm < 1.0,
            "replay of case {} ends {} mm off",
            c.id,
            c.particle_distance_mm
        );
        assert_eq!(c.actions, 1);
    }
    let flow = run("oracle-flow");
    let random = run("random");
    let (f, r) = (flow.summary.particle_distance_mm.mean, random.summary.particle_distance_mm.mean);
    assert!(f < 0.5 * r, "oracle-flow {f} mm vs random {r} mm");
    // Seeded: the same evaluation again gives the same actions and distances, bit for bit.
    let again = run("random");
    for (a, b) in random.cases.iter().zip(&again.cases) {
        assert_eq!(a.action_list, b.action_list);
        assert_eq!(a.particle_distance_mm.to_bits(), b.particle_distance_mm.to_bits());
    }
    assert!(resolve("no-such-policy", &[]).is_err());
}
