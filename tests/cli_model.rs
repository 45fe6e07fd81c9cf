//! The model commands as a user runs them: `features` writes what it
//! promises, `model-info` tells what was loaded, and bad inputs give one
//! clear error line and a non-zero exit code, never a panic.
use crate::support::requirements;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use candle_core::Device;
use requirements::Need;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_rdd-colmap"))
}

fn parity(name: &str) -> PathBuf {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/parity").join(name);
    assert!(p.exists(), "missing fixture {}", p.display());
    p
}

fn run(cmd: &mut Command) -> Output {
    cmd.output().expect("run rdd-colmap")
}

/// Exactly one line on stderr, starting with `error:`, mentioning `needle`.
fn assert_one_error_line(out: &Output, needle: &str) {
    assert!(!out.status.success(), "expected failure");
    let stderr = String::from_utf8_lossy(&out.stderr);
    let lines: Vec<&str> = stderr.lines().collect();
    assert_eq!(lines.len(), 1, "stderr: {stderr}");
    assert!(lines[0].starts_with("error: ") && lines[0].contains(needle), "stderr: {stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
}

#[test]
fn features_writes_keypoints_scores_descriptors_and_size() {
    if !requirements::met(&[Need::Shared]) {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("f.safetensors");
    let status = run(bin()
        .args(["--threads", "2", "features"])
        .arg(parity("image_b.png"))
        .arg("--weights")
        .arg(parity("v2_mini_shared.safetensors"))
        .arg("--model-config")
        .arg(parity("v2_mini_shared.yaml"))
        .args(["--max-keypoints", "300", "--dense", "200", "-o"])
        .arg(&out));
    assert!(status.status.success(), "{}", String::from_utf8_lossy(&status.stderr));
    let t = candle_core::safetensors::load(&out, &Device::Cpu).unwrap();
    let kps = t["keypoints"].to_vec2::<f32>().unwrap();
    assert_eq!(kps.len(), 300);
    assert!(kps.iter().all(|k| (0.0..333.0).contains(&k[0]) && (0.0..250.0).contains(&k[1])), "keypoints inside the 333x250 image");
    assert_eq!(t["scores"].dims(), &[300]);
    let desc = t["descriptors"].to_vec2::<f32>().unwrap();
    assert!(desc.iter().all(|d| d.len() == 64 && (d.iter().map(|x| x * x).sum::<f32>() - 1.0).abs() < 1e-4), "unit 64-d descriptors");
    assert_eq!(t["image_size"].to_vec1::<i64>().unwrap(), vec![333, 250]);
    assert!(t["keypoints_dense"].dim(0).unwrap() > 0);
    assert_eq!(t["descriptors_dense"].dim(1).unwrap(), 64);
}

#[test]
fn model_info_reports_what_the_shapes_and_config_say() {
    if !requirements::met(&[Need::Shared]) {
        return;
    }
    let out = run(bin().arg("model-info").arg("--weights").arg(parity("v2_mini.ckpt.pth")));
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8_lossy(&out.stdout);
    for needle in [
        "ConvNeXt, dims [32, 64, 128, 256], depths [1, 1, 2, 1]",
        "d_model:         64",
        "2 deformable layers, 8 heads, 4 points, ffn 128",
        "legacy, block dims [8, 16, 32, 64]",
        "embedded in the checkpoint",
    ] {
        assert!(text.contains(needle), "missing `{needle}` in:\n{text}");
    }
    let out = run(bin().arg("model-info").arg("--weights").arg(parity("cvpr_mini.pth")));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("ResNet") && text.contains("outputs [256, 512, 1024, 2048]") && text.contains("reference defaults"), "{text}");
}

#[test]
fn a_truncated_checkpoint_is_one_clear_error() {
    if !requirements::met(&[Need::Shared]) {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let bytes = std::fs::read(parity("cvpr_mini.pth")).unwrap();
    let cut = dir.path().join("cut.pth");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    assert_one_error_line(&run(bin().arg("model-info").arg("--weights").arg(&cut)), "cut.pth");
    let junk = dir.path().join("junk.pth");
    std::fs::write(&junk, b"not a checkpoint at all").unwrap();
    assert_one_error_line(&run(bin().arg("model-info").arg("--weights").arg(&junk)), "junk.pth");
}

#[test]
fn a_missing_checkpoint_names_the_file_and_the_reason_once() {
    let missing = tempfile::tempdir().unwrap().path().join("missing.pth");
    let out = run(bin().arg("model-info").arg("--weights").arg(&missing));
    assert_one_error_line(&out, "missing.pth");
    let stderr = String::from_utf8_lossy(&out.stderr);
    // The checkpoint error names its I/O error; the report must not repeat it as a cause.
    assert_eq!(stderr.matches("os error 2").count(), 1, "stderr: {stderr}");
}

#[test]
fn a_yaml_that_contradicts_the_tensors_is_one_clear_error() {
    if !requirements::met(&[Need::Shared]) {
        return;
    }
    // v2_mini_shared.yaml says shared_descriptor and d_model 64; cvpr_mini is a legacy ResNet.
    let out =
        run(bin().arg("model-info").arg("--weights").arg(parity("cvpr_mini.pth")).arg("--model-config").arg(parity("v2_mini_shared.yaml")));
    assert_one_error_line(&out, "the checkpoint's tensors say");
}

#[test]
fn an_undecodable_image_is_one_clear_error() {
    if !requirements::met(&[Need::Shared]) {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("broken.jpg");
    std::fs::write(&bad, b"\xff\xd8\xff\xe0 this is not really a jpeg").unwrap();
    let out = run(bin()
        .arg("features")
        .arg(&bad)
        .arg("--weights")
        .arg(parity("v2_mini_shared.safetensors"))
        .arg("--model-config")
        .arg(parity("v2_mini_shared.yaml"))
        .arg("-o")
        .arg(dir.path().join("x.safetensors")));
    assert_one_error_line(&out, "broken.jpg");
}

#[test]
fn without_weights_the_built_in_model_is_used() {
    if !requirements::met(&[Need::Shared]) {
        return;
    }
    let out = run(bin().arg("model-info"));
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("built-in rdd-small") && stdout.contains("embedded in the checkpoint"), "{stdout}");

    let dir = tempfile::tempdir().unwrap();
    let features = dir.path().join("f.safetensors");
    let out =
        run(bin().args(["--threads", "2", "features"]).arg(parity("image_a.png")).args(["--max-keypoints", "500", "-o"]).arg(&features));
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let t = candle_core::safetensors::load(&features, &Device::Cpu).unwrap();
    assert!(t["keypoints"].dim(0).unwrap() > 100, "the built-in model detects keypoints");
    // A yaml describes a checkpoint the user brings, never the built-in one.
    let out = run(bin().arg("model-info").arg("--model-config").arg(parity("v2_mini_shared.yaml")));
    assert_one_error_line(&out, "--model-config");
}

/// The keypoints `features` writes for the repository's parity photo with
/// the built-in model and `flags`.
fn builtin_keypoints(flags: &[&str]) -> Vec<Vec<f32>> {
    let image = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/parity/image_chelsea.png");
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("f.safetensors");
    let status = run(bin().args(["--threads", "2", "features"]).arg(&image).args(flags).arg("-o").arg(&out));
    assert!(status.status.success(), "{flags:?}: {}", String::from_utf8_lossy(&status.stderr));
    candle_core::safetensors::load(&out, &Device::Cpu).unwrap()["keypoints"].to_vec2::<f32>().unwrap()
}

/// `--gemm fp32` and `--kernel-path candle-ops` choose paths that compute
/// the default path's keypoints, within the parity tolerance (0.01 px for
/// 99% of them).
#[test]
fn the_compute_flags_choose_paths_that_agree() {
    let default = builtin_keypoints(&[]);
    assert!(default.len() > 100, "{} keypoints", default.len());
    for flags in [["--gemm", "fp32"], ["--kernel-path", "candle-ops"]] {
        let other = builtin_keypoints(&flags);
        assert_eq!(other.len(), default.len(), "{flags:?}: keypoint count");
        let near = |p: &Vec<f32>| other.iter().any(|q| (p[0] - q[0]).abs() <= 0.01 && (p[1] - q[1]).abs() <= 0.01);
        let close = default.iter().filter(|p| near(p)).count();
        assert!(close * 100 >= default.len() * 99, "{flags:?}: {close} of {} keypoints within 0.01 px", default.len());
    }
}

#[test]
fn a_device_this_binary_cannot_use_is_one_clear_error() {
    if !cfg!(feature = "cuda") {
        assert_one_error_line(&run(bin().args(["model-info", "--device", "cuda"])), "--features cuda");
    }
    assert_one_error_line(&run(bin().args(["model-info", "--device", "tpu"])), "expected cpu, cuda[:N] or metal[:N]");
    assert_one_error_line(&run(bin().args(["model-info", "--device", "cuda:x"])), "not a device number");
}
