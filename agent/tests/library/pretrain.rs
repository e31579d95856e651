//! Pretraining on synthetic recordings: a square moving on a 16×16 image, driven by a 2-D action
//! with a known linear effect, written as the `.npz` files `envserver serve --record` writes.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use agent::checkpoint::{self, Meta};
use agent::demos::{self, DemoEpisode, DemosError};
use agent::dynamics::{Dynamics, DynamicsConfig};
use agent::embedding::{EmbeddingConfig, Tcn};
use agent::env::record::Recording;
use agent::pretrain::{self, PretrainConfig, PretrainError, Pretrained, Stage};
use agent::replay::Replay;
use candle_core::{Device, Tensor};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const SIDE: usize = 16;
const SQUARE: f64 = 5.0;
const LIMIT: f64 = SIDE as f64 - SQUARE;
/// Asymmetric box: centre (0, 0.5), half-widths (2, 0.5).
const LOW: [f64; 2] = [-2.0, 0.0];
const HIGH: [f64; 2] = [2.0, 1.0];
/// Pixels moved per unit of normalised action.
const GAIN: f64 = 1.5;
const EPISODES: usize = 16;
const STEPS: usize = 12;
const SPEC: &str = "5ec0000000000000000000000000000000000000000000000000000000000001";

/// One synthetic episode: what the env did, in env units.
struct Truth {
    frames: Vec<u8>,
    actions: Vec<[f32; 2]>,
    rewards: Vec<f64>,
    terminated: bool,
    success: bool,
}

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("agent-pretrain-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// The square at top-left `p`, anti-aliased so the image changes smoothly with `p`.
fn render(p: [f64; 2], out: &mut Vec<u8>) {
    let overlap = |a: f64, lo: f64| ((a + 1.0).min(lo + SQUARE) - a.max(lo)).max(0.0);
    for i in 0..SIDE {
        for j in 0..SIDE {
            let cov = overlap(j as f64, p[0]) * overlap(i as f64, p[1]);
            out.extend([(30.0 + 210.0 * cov) as u8, (200.0 - 150.0 * cov) as u8, (20 + 8 * i) as u8]);
        }
    }
}

fn episode(r: &mut ChaCha8Rng, index: usize) -> Truth {
    let mut p = [r.random_range(1.0..LIMIT - 1.0), r.random_range(1.0..LIMIT - 1.0)];
    let mut t =
        Truth { frames: Vec::new(), actions: Vec::new(), rewards: Vec::new(), terminated: false, success: false };
    render(p, &mut t.frames);
    for _ in 0..STEPS {
        let n: [f64; 2] = [r.random_range(-1.0..1.0), r.random_range(-1.0..1.0)];
        let a = [(0.0 + 2.0 * n[0]) as f32, (0.5 + 0.5 * n[1]) as f32];
        // The env sees the f32 action, so the motion follows it, not the f64 draw.
        for d in 0..2 {
            let nd = (a[d] as f64 - (LOW[d] + HIGH[d]) / 2.0) / ((HIGH[d] - LOW[d]) / 2.0);
            p[d] = (p[d] + GAIN * nd).clamp(0.0, LIMIT);
        }
        render(p, &mut t.frames);
        t.actions.push(a);
        t.rewards.push(-((p[0] - LIMIT / 2.0).abs() + (p[1] - LIMIT / 2.0).abs()));
    }
    t.success = index % 3 == 1;
    t.terminated = t.success;
    t
}

/// An `.npy` file (format 1.0, C order).
fn npy(descr: &str, shape: &[usize], data: &[u8]) -> Vec<u8> {
    let dims: Vec<String> = shape.iter().map(usize::to_string).collect();
    let shape = if dims.len() == 1 { format!("({},)", dims[0]) } else { format!("({})", dims.join(", ")) };
    let mut header = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape}, }}");
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend((header.len() as u16).to_le_bytes());
    out.extend(header.as_bytes());
    out.extend(data);
    out
}

/// Writes `t` as `envserver serve --record` would (uncompressed `.npz`, PROTOCOL.md §11).
fn write_npz(path: &Path, t: &Truth, spec: &str, episode: usize) {
    let steps = t.actions.len();
    let flags = |set: bool| -> Vec<u8> { (0..steps).map(|k| (set && k + 1 == steps) as u8).collect() };
    let info: Vec<serde_json::Value> =
        (0..=steps).map(|k| serde_json::json!({"is_success": k == steps && t.success})).collect();
    let meta = serde_json::json!({"env": "square", "boot": "b", "episode": episode, "seed": episode,
        "termination": if t.terminated { "success" } else { "time_limit" }, "spec_sha256": spec});
    let info = serde_json::to_vec(&info).unwrap();
    let meta = serde_json::to_vec(&meta).unwrap();
    let actions: Vec<u8> = t.actions.iter().flatten().flat_map(|v| v.to_le_bytes()).collect();
    let rewards: Vec<u8> = t.rewards.iter().flat_map(|v| v.to_le_bytes()).collect();
    let entries = [
        ("obs.image", npy("|u1", &[steps + 1, SIDE, SIDE, 3], &t.frames)),
        ("action", npy("<f4", &[steps, 2], &actions)),
        ("reward", npy("<f8", &[steps], &rewards)),
        ("terminated", npy("|b1", &[steps], &flags(t.terminated))),
        ("truncated", npy("|b1", &[steps], &flags(!t.terminated))),
        ("is_success", npy("|b1", &[steps], &flags(t.success))),
        ("info_json", npy("|u1", &[info.len()], &info)),
        ("meta_json", npy("|u1", &[meta.len()], &meta)),
    ];
    let mut zip = zip::ZipWriter::new(std::fs::File::create(path).unwrap());
    let opts = zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Stored);
    for (name, bytes) in entries {
        zip.start_file(format!("{name}.npy"), opts).unwrap();
        zip.write_all(&bytes).unwrap();
    }
    zip.finish().unwrap();
}

struct Fixture {
    truths: Vec<Truth>,
    recs: Vec<Recording>,
    pre: Pretrained,
    episodes: Vec<DemoEpisode>,
    seconds: f64,
}

fn config() -> PretrainConfig {
    PretrainConfig {
        embedding: EmbeddingConfig { image: [64, 64], channels: 8, ..EmbeddingConfig::default() },
        tcn_updates: 400,
        tcn_batch: 16,
        psi_updates: 800,
        psi_batch: 64,
        seed: 7,
        ..PretrainConfig::paper(3)
    }
}

/// One pretraining run shared by every test that only reads it.
fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let dir = temp_dir("demos");
        let mut r = ChaCha8Rng::seed_from_u64(3);
        let truths: Vec<Truth> = (0..EPISODES).map(|i| episode(&mut r, i)).collect();
        for (i, t) in truths.iter().enumerate() {
            write_npz(&dir.join(format!("episode_b_{i:015}.npz")), t, SPEC, i);
        }
        let recs = demos::open_recordings(&dir).unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
        let start = std::time::Instant::now();
        let (mut tcn_steps, mut psi_steps) = (0, 0);
        let pre = pretrain::pretrain(&recs, &config(), &LOW, &HIGH, |stage, _, loss| {
            assert!(loss.is_finite(), "{stage:?} loss {loss}");
            match stage {
                Stage::Tcn => tcn_steps += 1,
                Stage::Psi => psi_steps += 1,
            }
        })
        .unwrap();
        let seconds = start.elapsed().as_secs_f64();
        assert_eq!((tcn_steps, psi_steps), (400, 800), "progress sees every update");
        let episodes = demos::demo_episodes(&pre.tcn, &recs, Some("image"), 3, &LOW, &HIGH).unwrap();
        Fixture { truths, recs, pre, episodes, seconds }
    })
}

#[test]
fn states_start_with_the_first_latent_filling_the_stack_then_shift() {
    let f = fixture();
    let tcn = &f.pre.tcn;
    let one = demos::demo_states(tcn, &f.recs[0], Some("image"), 1).unwrap();
    let three = demos::demo_states(tcn, &f.recs[0], Some("image"), 3).unwrap();
    assert_eq!((one.len(), three.len()), (STEPS + 1, STEPS + 1));
    let z = |t: usize| one[t].clone();
    assert_eq!(three[0], [z(0), z(0), z(0)].concat());
    assert_eq!(three[1], [z(0), z(0), z(1)].concat());
    for (t, state) in three.iter().enumerate().skip(2) {
        assert_eq!(state, &[z(t - 2), z(t - 1), z(t)].concat(), "state {t}");
    }
    // Batched embedding is the embedding of each frame on its own.
    let frame = SIDE * SIDE * 3;
    for t in [0, 5, STEPS] {
        let alone = tcn.embed(&[&f.truths[0].frames[t * frame..(t + 1) * frame]]).unwrap().remove(0);
        let gap = alone.iter().zip(&one[t]).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        assert!(gap < 1e-5, "frame {t}: batched and single embeddings differ by {gap}");
    }
    let norm = one[3].iter().map(|v| v * v).sum::<f32>().sqrt();
    assert!((norm - 1.0).abs() < 1e-4, "latents lie on the unit sphere, |z| = {norm}");
    assert_eq!(
        agent::dynamics::stack_latents(&[vec![1.0], vec![2.0], vec![3.0]], 2),
        [vec![1.0, 1.0], vec![1.0, 2.0], vec![2.0, 3.0]]
    );
}

#[test]
fn actions_are_normalised_with_the_box_centre_and_half_width_and_flags_kept() {
    let f = fixture();
    assert_eq!(f.episodes.len(), EPISODES);
    for (e, t) in f.episodes.iter().zip(&f.truths) {
        assert_eq!((e.states.len(), e.actions.len(), e.rewards.len()), (STEPS + 1, STEPS, STEPS));
        for (got, a) in e.actions.iter().zip(&t.actions) {
            let want = [(a[0] as f64 - 0.0) / 2.0, (a[1] as f64 - 0.5) / 0.5];
            for d in 0..2 {
                assert!((got[d] as f64 - want[d]).abs() < 1e-6, "normalised {got:?}, want {want:?}");
                assert!(got[d].abs() <= 1.0 + 1e-6);
            }
        }
        let rewards: Vec<f32> = t.rewards.iter().map(|&r| r as f32).collect();
        assert_eq!(e.rewards, rewards);
        assert_eq!((e.terminated, e.truncated, e.success), (t.terminated, !t.terminated, t.success));
    }
    let tcn = &f.pre.tcn;
    let err = demos::demo_episodes(tcn, &f.recs, Some("image"), 3, &LOW[..1], &HIGH[..1]).err().unwrap();
    assert!(matches!(err, DemosError::Bounds(_)), "{err}");
    let err = demos::demo_episodes(tcn, &f.recs, Some("image"), 3, &[0.0, 1.0], &[1.0, 1.0]).err().unwrap();
    assert!(matches!(err, DemosError::Bounds(_)), "{err}");
    let err = demos::demo_episodes(tcn, &f.recs, Some("depth"), 3, &LOW, &HIGH).err().unwrap();
    assert!(err.to_string().contains("obs.depth"), "{err}");
}

#[test]
fn seeding_pushes_the_first_successful_episodes_whole() {
    let f = fixture();
    let successful: Vec<&DemoEpisode> = f.episodes.iter().filter(|e| e.success).collect();
    assert_eq!(successful.len(), 5, "episodes 1, 4, 7, 10, 13 succeed");
    let mut replay = Replay::new(1000, 60, 2, 0);
    assert_eq!(demos::seed_replay(&mut replay, &f.episodes, 3), 3);
    assert_eq!(replay.len(), 3 * STEPS);
    for (k, e) in successful[..3].iter().enumerate() {
        for t in 0..STEPS {
            let tr = replay.get(k * STEPS + t);
            assert_eq!((&tr.z, &tr.a, tr.r, &tr.z_next), (&e.states[t], &e.actions[t], e.rewards[t], &e.states[t + 1]));
            assert_eq!((tr.terminated, tr.truncated), (t + 1 == STEPS, false), "episode {k} step {t}");
        }
    }
    let mut all = Replay::new(1000, 60, 2, 0);
    assert_eq!(demos::seed_replay(&mut all, &f.episodes, 100), 5, "no more than the successful ones");
    assert_eq!(all.len(), 5 * STEPS);
}

#[test]
fn psi_predicts_better_than_no_change_and_its_error_grows_with_the_horizon() {
    let f = fixture();
    let l = &f.pre.losses;
    eprintln!("pretraining took {:.1} s; losses {l:?}", f.seconds);
    let (ae, contr, psi) = (l.tcn_ae.unwrap(), l.tcn_contr.unwrap(), l.psi.unwrap());
    assert!(ae.is_finite() && contr.is_finite() && psi.is_finite());
    assert_eq!((l.psi_multistep.len(), l.still_multistep.len()), (5, 5));
    assert!(
        l.psi_multistep[0] < 0.35 * l.still_multistep[0],
        "1-step: Ψ {:.4} vs no change {:.4}",
        l.psi_multistep[0],
        l.still_multistep[0]
    );
    for k in 1..5 {
        assert!(l.psi_multistep[k] > l.psi_multistep[k - 1], "Ψ's error should grow with k: {:?}", l.psi_multistep);
        assert!(
            l.psi_multistep[k] < l.still_multistep[k],
            "k = {}: {:?} vs {:?}",
            k + 1,
            l.psi_multistep,
            l.still_multistep
        );
    }
    let trajectories: Vec<_> = f.episodes.iter().map(DemoEpisode::trajectory).collect();
    assert_eq!(agent::dynamics::multistep_error(&f.pre.psi, &trajectories, 5).unwrap(), l.psi_multistep);
    // The 1-step error equals Eq. 5's loss without ε, over every transition.
    let n = (EPISODES * STEPS) as f64;
    let mean: f64 = f
        .episodes
        .iter()
        .flat_map(|e| (0..STEPS).map(move |t| (e, t)))
        .map(|(e, t)| {
            let z = Tensor::from_slice(&e.states[t], (1, 60), &Device::Cpu).unwrap();
            let a = Tensor::from_slice(&e.actions[t], (1, 2), &Device::Cpu).unwrap();
            let p: Vec<f32> = f.pre.psi.predict_latent(&z, &a).unwrap().flatten_all().unwrap().to_vec1().unwrap();
            p.iter().zip(&e.states[t + 1][40..]).map(|(a, b)| ((a - b) as f64).powi(2)).sum::<f64>().sqrt()
        })
        .sum::<f64>()
        / n;
    assert!((mean - l.psi_multistep[0]).abs() < 1e-4, "{mean} vs {}", l.psi_multistep[0]);
    // An untrained Ψ does no better than standing still: the margin above is learnt.
    let fresh = Dynamics::new(DynamicsConfig::paper(20, 3, 2), 7, &Device::Cpu).unwrap();
    let untrained = agent::dynamics::multistep_error(&fresh, &trajectories, 1).unwrap()[0];
    assert!(untrained > l.still_multistep[0], "untrained Ψ {untrained:.4} vs no change {:.4}", l.still_multistep[0]);
    // Longer horizons than any episode stop the vector early.
    let short = [(&f.episodes[0].states[..3], &f.episodes[0].actions[..2])];
    assert_eq!(agent::dynamics::multistep_error(&f.pre.psi, &short, 5).unwrap().len(), 2);
    assert_eq!(agent::dynamics::still_error(&short, 20, 5).len(), 2);
}

#[test]
fn save_and_load_reproduce_embeddings_and_predictions_bit_for_bit() {
    let f = fixture();
    let dir = temp_dir("checkpoint");
    f.pre.save(&dir).unwrap();
    let back = Pretrained::load(&dir).unwrap();
    assert_eq!(back.cfg, f.pre.cfg);
    assert_eq!(back.cfg.embedding.image, [SIDE, SIDE], "the image size is taken from the demonstrations");
    assert_eq!(back.tcn.config(), f.pre.tcn.config());
    assert_eq!(back.psi.config(), f.pre.psi.config());
    assert_eq!((back.spec_sha256.as_str(), &back.action_low[..], &back.action_high[..]), (SPEC, &LOW[..], &HIGH[..]));
    assert_eq!(back.losses, f.pre.losses);
    let frames: Vec<&[u8]> = f.truths[2].frames.chunks_exact(SIDE * SIDE * 3).collect();
    let bits = |v: Vec<Vec<f32>>| -> Vec<u32> { v.into_iter().flatten().map(f32::to_bits).collect() };
    assert_eq!(bits(back.tcn.embed(&frames).unwrap()), bits(f.pre.tcn.embed(&frames).unwrap()));
    let z: Vec<f32> = f.episodes[2].states[..STEPS].concat();
    let a: Vec<f32> = f.episodes[2].actions.concat();
    let z = Tensor::from_vec(z, (STEPS, 60), &Device::Cpu).unwrap();
    let a = Tensor::from_vec(a, (STEPS, 2), &Device::Cpu).unwrap();
    let predict = |p: &Pretrained| -> Vec<u32> {
        let next: Vec<Vec<f32>> = p.psi.next_state(&z, &a).unwrap().to_vec2().unwrap();
        bits(next)
    };
    assert_eq!(predict(&back), predict(&f.pre));
    back.check_spec(SPEC, &dir).unwrap();
    let err = back.check_spec("other", &dir).unwrap_err();
    assert!(err.to_string().contains("other"), "{err}");
    // A checkpoint of other networks is not taken for a pretraining one.
    let other = temp_dir("not-pretrain");
    let meta = Meta { format: 1, spec_sha256: SPEC.into(), config: serde_json::json!({"kind": "ddpg"}) };
    checkpoint::save(&other, &[("tcn.", f.pre.tcn.params())], &meta).unwrap();
    assert!(matches!(Pretrained::load(&other), Err(PretrainError::NotPretrained { .. })));
    std::fs::remove_dir_all(dir).unwrap();
    std::fs::remove_dir_all(other).unwrap();
}

#[test]
fn mixed_envs_and_empty_directories_are_refused_with_what_to_do() {
    let dir = temp_dir("mixed");
    let mut r = ChaCha8Rng::seed_from_u64(1);
    let (a, b) = (dir.join("episode_b_000000000000000.npz"), dir.join("episode_b_000000000000001.npz"));
    write_npz(&a, &episode(&mut r, 0), SPEC, 0);
    write_npz(&b, &episode(&mut r, 1), "another-spec", 1);
    let recs = demos::open_recordings(&dir).unwrap();
    let err = pretrain::pretrain(&recs, &config(), &LOW, &HIGH, |_, _, _| panic!("nothing may train")).err().unwrap();
    let PretrainError::Demos(DemosError::SpecMismatch { first, other, .. }) = &err else {
        panic!("want SpecMismatch, got {err}")
    };
    assert_eq!((first, other), (&a, &b));
    let text = err.to_string();
    assert!(text.contains("episode_b_000000000000001.npz") && text.contains("another-spec"), "{text}");
    assert!(matches!(
        pretrain::pretrain(&[], &config(), &LOW, &HIGH, |_, _, _| ()),
        Err(PretrainError::Demos(DemosError::NoRecordings))
    ));

    let empty = temp_dir("empty");
    let err = demos::open_recordings(&empty).unwrap_err();
    assert!(matches!(&err, DemosError::EmptyDir { dir } if dir == &empty), "{err}");
    assert!(err.to_string().contains("py_envs.baxter.collect"), "{err}");
    std::fs::remove_dir_all(dir).unwrap();
    std::fs::remove_dir_all(empty).unwrap();
}

#[test]
fn psi_alone_on_a_reused_embedding_keeps_it_and_scores_held_out_episodes() {
    let f = fixture();
    let tcn = Tcn::new(f.pre.tcn.config().clone(), 0, &Device::Cpu).unwrap();
    tcn.params().copy_from(f.pre.tcn.params()).unwrap();
    let cfg = PretrainConfig { psi_residual: true, psi_sphere: true, ..config() };
    // Train on all but the last two episodes; they are held out.
    let (train, held) = f.recs.split_at(f.recs.len() - 2);
    let mut steps = 0;
    let mut p = pretrain::pretrain_psi(tcn, train, &cfg, &LOW, &HIGH, |_, _| steps += 1).unwrap();
    assert_eq!(steps, 800);
    assert_eq!((p.losses.tcn_ae, p.losses.tcn_contr), (None, None), "no embedding update ran");
    assert!((p.psi.config().residual, p.psi.config().sphere) == (true, true));
    let probe = &f.episodes[0].states[0];
    let frame = demos::demo_states(&p.tcn, &f.recs[0], Some("image"), 3).unwrap();
    assert_eq!(&frame[0], probe, "the embedding is the one given, unchanged");
    // The sphere head's predictions are unit latents.
    let z = Tensor::from_slice(probe, (1, 60), &Device::Cpu).unwrap();
    let a = Tensor::from_slice(&f.episodes[0].actions[0], (1, 2), &Device::Cpu).unwrap();
    let y: Vec<f32> = p.psi.predict_latent(&z, &a).unwrap().flatten_all().unwrap().to_vec1().unwrap();
    let norm = y.iter().map(|v| v * v).sum::<f32>().sqrt();
    assert!((norm - 1.0).abs() < 1e-5, "‖Ψ̄‖ = {norm}");
    p.score_holdout(held).unwrap();
    let held_eps: Vec<_> = f.episodes[f.episodes.len() - 2..].iter().map(DemoEpisode::trajectory).collect();
    assert_eq!(p.losses.holdout_multistep, agent::dynamics::multistep_error(&p.psi, &held_eps, 5).unwrap());
    assert_eq!(p.losses.holdout_still, agent::dynamics::still_error(&held_eps, 20, 5));
    assert!(
        p.losses.holdout_multistep[0] < p.losses.holdout_still[0],
        "held out, 1 step: Ψ {:?} vs no change {:?}",
        p.losses.holdout_multistep,
        p.losses.holdout_still
    );
}

/// With the prediction term, each triple's action is the recorded a_t between its two frames,
/// normalised with the box; pretraining records the action size and the term's error, and the
/// saved embedding (its P included) loads back to the same latents, bit for bit.
#[test]
fn the_prediction_term_reads_each_steps_action_and_survives_save_and_load() {
    let f = fixture();
    let demos =
        agent::embedding::Demonstrations::from_recordings_with_actions(&f.recs, Some("image"), &LOW, &HIGH).unwrap();
    let mut r = ChaCha8Rng::seed_from_u64(5);
    let plain = agent::embedding::Demonstrations::from_recordings(&f.recs, Some("image")).unwrap();
    let ([it, it1, _], a) = demos.triples_with_actions(40, &mut r);
    let same = plain.triples(40, &mut ChaCha8Rng::seed_from_u64(5));
    assert_eq!((&same[0], &same[1]), (&it, &it1), "the same draws as without actions");
    assert_eq!(a.len(), 40 * 2);
    let frame = SIDE * SIDE * 3;
    for k in 0..40 {
        let found = f.truths.iter().any(|t| {
            (0..STEPS).any(|s| {
                let norm = [t.actions[s][0] as f64 / 2.0, (t.actions[s][1] as f64 - 0.5) / 0.5];
                t.frames[s * frame..(s + 1) * frame] == *it[k]
                    && t.frames[(s + 1) * frame..(s + 2) * frame] == *it1[k]
                    && (0..2).all(|d| (norm[d] - a[2 * k + d] as f64).abs() < 1e-6)
            })
        });
        assert!(found, "triple {k}: no step of the recordings has these frames and action {:?}", &a[2 * k..2 * k + 2]);
    }
    let cfg = PretrainConfig {
        embedding: EmbeddingConfig { predict: 1.0, ..config().embedding },
        tcn_updates: 30,
        psi_updates: 20,
        ..config()
    };
    let pre = pretrain::pretrain(&f.recs, &cfg, &LOW, &HIGH, |_, _, loss| assert!(loss.is_finite())).unwrap();
    assert_eq!((pre.cfg.embedding.actions, pre.cfg.embedding.predict), (2, 1.0));
    let pred = pre.losses.tcn_pred.expect("the term's error is recorded");
    assert!(pred.is_finite() && pred > 0.0, "{pred}");
    assert!(f.pre.losses.tcn_pred.is_none(), "and not without the term");
    let dir = temp_dir("predict");
    pre.save(&dir).unwrap();
    let back = Pretrained::load(&dir).unwrap();
    assert_eq!(back.tcn.config(), pre.tcn.config());
    let frames: Vec<&[u8]> = f.truths[1].frames.chunks_exact(frame).collect();
    let bits = |v: Vec<Vec<f32>>| -> Vec<u32> { v.into_iter().flatten().map(f32::to_bits).collect() };
    assert_eq!(bits(back.tcn.embed(&frames).unwrap()), bits(pre.tcn.embed(&frames).unwrap()));
    std::fs::remove_dir_all(dir).unwrap();
}
