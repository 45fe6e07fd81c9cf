#!/usr/bin/env python3
"""Makes fixtures/parity/: the official RDD implementation's outputs
(github:xtcpete/rdd, CPU, fp32) for the parity tests that run on a fresh
clone (tests/model_parity.rs), without ../shared.

Cases (each `<case>.expected.safetensors`, f32, keyed as ../shared/parity's
files: `<image>.preprocessed`, `.descriptor_map`, `.scoremap`,
`.matchability`, `.keypoints`, `.scores`, `.scores_at_keypoints`,
`.descriptors`, `.keypoints_dense`, `.scores_dense`, `.descriptors_dense`;
no backbone or position maps, to keep the bytes down):

- `builtin_v2`: fixtures/parity/builtin_v2.safetensors (the built-in model
  of training step 1350, kept beside its fixture so that the case does not
  change with the built-in model; ConvNeXt, d_model 64, legacy detector),
  its config from the file's `rdd_model_config` metadata over the
  reference's defaults, top_k 512 (the fixture's metadata records the
  FNV-1a of that file).
- `cvpr_tiny`: ../shared/parity/cvpr_mini.pth (ResNet-50 family, random
  weights) rounded to f16, written as `cvpr_tiny.safetensors` (f16) with
  `cvpr_tiny.yaml`; the reference computes with the rounded weights
  converted back to f32, so both sides use exactly the same weights.

The image, `image_chelsea.png` (180x135, not a multiple of 32: the reference
resizes it to 160x128), is fixtures/training-photos/chelsea.png cropped to
4:3 and resized with Pillow's Lanczos filter. Both cases use it, top_k 512,
and the dense (RDD*) outputs are `extract_dense(n_limit=1000, thr=0.01)`.
`scores` is what the reference's extract() returns (~0, its known quirk:
see ../shared/parity/README.md); `scores_at_keypoints` is the score map
sampled bilinearly at the keypoints in the /32 frame.

    python scripts/make_parity_fixtures.py REFERENCE_SRC OUT_DIR [--shared DIR]

REFERENCE_SRC is the reference repository's src/ folder, OUT_DIR normally
fixtures/parity. Needs torch, torchvision, timm, kornia, yacs, numpy,
safetensors and Pillow. The deformable attention runs the reference's own
pure-PyTorch core (`ms_deform_attn_core_pytorch`), patched in at run time
in place of the compiled extension. `--shared` (default ../shared/parity
beside the repository) is where cvpr_mini.pth and cvpr_mini.yaml are read
from (without them, the committed fixtures/parity/cvpr_tiny.* are used:
rounding them again changes nothing); when that folder also holds
v2_mini.ckpt.pth, the harness is first checked against the
official fixtures (the v2_mini and cvpr_mini expected outputs) on their
images, with the parity tolerances, and the script
stops if it does not reproduce them. Deterministic: one thread, no random
numbers.
"""
import argparse
import copy
import importlib.machinery
import importlib.util
import json
import sys
import types
import warnings
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from PIL import Image
from safetensors import safe_open
from safetensors.torch import load_file, save_file

REPO = Path(__file__).resolve().parent.parent
TOP_K = 512
DENSE_LIMIT, DENSE_THR = 1000, 0.01
IMAGE_NAME, IMAGE_SIZE = "chelsea", (180, 135)

torch.set_num_threads(1)
torch.use_deterministic_algorithms(True)


def load_reference(src):
    """Imports the reference's src/ as the package `rddref`, deformable
    attention on its pure-PyTorch core, no downloads."""
    torch.hub.load_state_dict_from_url = torch.hub.download_url_to_file = _no_download
    spec = importlib.machinery.ModuleSpec("rddref", None, is_package=True)
    spec.submodule_search_locations = [str(Path(src).resolve())]
    sys.modules["rddref"] = importlib.util.module_from_spec(spec)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the missing-extension warning
        import rddref.models.ops.modules.ms_deform_attn as msda
        import rddref.RDD as rdd
        import rddref.models.backbone as backbone
        from rddref.config.default import get_cfg_defaults
        from rddref.models.soft_detect import simple_nms
        from rddref.utils.misc import lower_config

    class PytorchCore:
        @staticmethod
        def apply(value, shapes, level_start_index, locations, weights, im2col_step):
            return msda.ms_deform_attn_core_pytorch(value, shapes, locations, weights)

    msda.MSDeformAttnFunction = PytorchCore
    defaults = lambda: lower_config(get_cfg_defaults())["rdd"]  # noqa: E731
    return types.SimpleNamespace(rdd=rdd, backbone=backbone, simple_nms=simple_nms, defaults=defaults)


def _no_download(*args, **kwargs):
    raise RuntimeError("the reference tried to download weights")


def merged(base, update):
    out = copy.deepcopy(base)
    for k, v in update.items():
        out[k] = merged(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def build(ref, config, state):
    """The reference model for `config` with `state` loaded strictly. The
    backbones' sizes (ConvNeXt dims and depths, ResNet blocks and width) are
    read from the state_dict's shapes, as the checkpoints' names do not say
    them (mini checkpoints)."""
    config = merged(ref.defaults(), config)
    config["descriptor"]["pretrain_backbone"] = False
    config["top_k"] = TOP_K
    name = config["descriptor"]["backbone"]
    bb = ref.backbone
    if name.startswith("convnext"):
        prefix = "descriptor.backbone.0.encoder.model."
        dims = [state[f"{prefix}downsample_layers.{i}.{0 if i == 0 else 1}.bias"].numel() for i in range(4)]
        depths = [1 + max(int(k[len(prefix):].split(".")[2]) for k in state if k.startswith(f"{prefix}stages.{i}.")) for i in range(4)]
        from rddref.models.convnext import ConvNeXt

        bb.CONVNEXT_BUILDERS[name] = lambda pretrained=False, in_22k=False, **kw: ConvNeXt(depths=depths, dims=dims, remove_head=True)
        bb.MODEL_TO_NUM_CHANNELS[name] = dims
    else:
        from torchvision.models.resnet import Bottleneck, ResNet

        prefix = "descriptor.backbone.0.encoder.body."
        layers = [1 + max(int(k[len(prefix):].split(".")[1]) for k in state if k.startswith(f"{prefix}layer{i}.")) for i in range(1, 5)]
        width = state[f"{prefix}layer1.0.conv1.weight"].shape[0]  # planes 64 * width_per_group / 64
        bb.RESNET_BUILDERS[name] = lambda weights=None, **kw: ResNet(Bottleneck, layers, width_per_group=width, **kw)
    model = ref.rdd.build(config=config)
    missing, unexpected = model.load_state_dict(with_bookkeeping(model, state), strict=True)
    assert not missing and not unexpected
    model.eval()  # the reference's eval() also sets the soft detector (top_k, threshold)
    return model, config


def with_bookkeeping(model, state):
    """Adds the BatchNorm counters a state_dict may lack (never computed with)."""
    state = dict(state)
    for k, v in model.state_dict().items():
        if k.endswith("num_batches_tracked") and k not in state:
            state[k] = torch.zeros_like(v)
    return state


def read_image(path):
    return torch.from_numpy(np.asarray(Image.open(path).convert("RGB"), dtype=np.float32) / 255.0).permute(2, 0, 1)[None].contiguous()


@torch.inference_mode()
def outputs(ref, model, image, prefix):
    """What ../shared/parity's expected files hold for one image (less the
    matcher cases), computed by the reference."""
    x, rh, rw = model.preprocess_tensor(image)
    captured = {}
    hook = model.descriptor.backbone.register_forward_hook(lambda m, i, o: captured.update(backbone=o))
    descriptor_map, scoremap, matchability = model.forward(x)
    hook.remove()
    features, pos = captured["backbone"]
    kp32, _, _ = model.softdetect(scoremap, normalized_coordinates=False)
    h, w = scoremap.shape[-2:]
    grid = (kp32[0] / kp32[0].new_tensor([w - 1, h - 1]) * 2 - 1).view(1, 1, -1, 2)
    at_keypoints = F.grid_sample(scoremap, grid, mode="bilinear", align_corners=True)[0, 0, 0]
    sparse = model.extract(image)[0]
    dense = model.extract_dense(image, n_limit=DENSE_LIMIT, thr=DENSE_THR)[0]
    out = {
        "preprocessed": x,
        "descriptor_map": descriptor_map,
        "scoremap": scoremap,
        "matchability": matchability,
        "keypoints": sparse["keypoints"],
        "scores": sparse["scores"],
        "scores_at_keypoints": at_keypoints,
        "descriptors": sparse["descriptors"],
        "keypoints_dense": dense["keypoints_dense"],
        "scores_dense": dense["scores_dense"],
        "descriptors_dense": dense["descriptors_dense"],
    }
    # A fixture both sides can agree on: the top_k-th NMS peak is above 0 and
    # not tied with the next, so no tie decides which keypoints are kept.
    radius = model.softdetect.radius
    peaks = ref.simple_nms(scoremap, radius)
    peaks[..., : radius + 1, :] = peaks[..., :, : radius + 1] = 0
    peaks[..., h - radius :, :] = peaks[..., :, w - radius :] = 0
    top = peaks.flatten().topk(TOP_K + 1).values
    assert top[TOP_K - 1] > 0 and top[TOP_K - 1] > top[TOP_K], f"{prefix}: the top-{TOP_K} NMS peaks end on {top[TOP_K - 1:]}"
    assert torch.equal(dense["keypoints"], sparse["keypoints"]), "extract and extract_dense disagree"
    extra = {f"backbone.{l}": f.tensors for l, f in enumerate(features)}
    extra["pos.0"] = pos[0]
    out = {k: v.float().contiguous() for k, v in out.items()}
    return {f"{prefix}.{k}": v for k, v in out.items()}, {f"{prefix}.{k}": v.float() for k, v in extra.items()}


def close_maps(name, ours, ref):
    scale = ref.abs().max().clamp_min(1e-12)
    diff = (ours - ref).abs().max()
    assert ours.shape == ref.shape and diff / scale <= 1e-4, f"{name}: max abs difference {diff} of {scale}"
    return float(diff / scale)


def close_points(name, kp, desc, ref_kp, ref_desc):
    assert kp.shape == ref_kp.shape, f"{name}: count {kp.shape} vs {ref_kp.shape}"
    dist = torch.cdist(ref_kp.double(), kp.double())
    nearest = dist.min(dim=1)
    matched = nearest.values <= 0.01
    cos = (ref_desc * desc[nearest.indices]).sum(-1)[matched]
    assert matched.float().mean() >= 0.99 and (cos >= 0.9999).all(), f"{name}: {int(matched.sum())} matched, cosine {cos.min()}"
    return float(nearest.values.max()), float(cos.min())


def verify_against_shared(ref, shared):
    """Our harness on the official fixtures' checkpoints and images must give
    their expected outputs, within the parity tolerances."""
    lightning = types.ModuleType("lightning.fabric.utilities.data")
    lightning.AttributeDict = type("AttributeDict", (dict,), {})
    for name in ("lightning", "lightning.fabric", "lightning.fabric.utilities"):
        sys.modules.setdefault(name, types.ModuleType(name))
    sys.modules["lightning.fabric.utilities.data"] = lightning
    ckpt = torch.load(shared / "v2_mini.ckpt.pth", map_location="cpu", weights_only=False)
    state = {k.removeprefix("model."): v for k, v in ckpt["state_dict"].items()}
    cases = {
        "v2_mini": (dict(ckpt["hyper_parameters"]["model_config"]), state),
        "cvpr_mini": (yaml_config(ref, shared / "cvpr_mini.yaml"), torch.load(shared / "cvpr_mini.pth", map_location="cpu")),
    }
    for case, (config, state) in cases.items():
        model, _ = build(ref, config, state)
        expected = load_file(shared / f"{case}.expected.safetensors")
        worst = {"maps": 0.0, "px": 0.0, "cos": 1.0}
        for image in ("a", "b"):
            ours, extra = outputs(ref, model, read_image(shared / f"image_{image}.png"), image)
            ours.update(extra)
            for k in ("preprocessed", "descriptor_map", "scoremap", "matchability", "backbone.0", "backbone.1", "backbone.2", "backbone.3", "pos.0"):
                worst["maps"] = max(worst["maps"], close_maps(f"{case} {image}.{k}", ours[f"{image}.{k}"], expected[f"{image}.{k}"]))
            for suffix in ("", "_dense"):
                px, cos = close_points(f"{case} {image}{suffix}", ours[f"{image}.keypoints{suffix}"], ours[f"{image}.descriptors{suffix}"], expected[f"{image}.keypoints{suffix}"], expected[f"{image}.descriptors{suffix}"])
                worst["px"], worst["cos"] = max(worst["px"], px), min(worst["cos"], cos)
            for k in ("scores", "scores_at_keypoints", "scores_dense"):
                d = float((ours[f"{image}.{k}"] - expected[f"{image}.{k}"]).abs().max())
                assert d <= 1e-4, f"{case} {image}.{k}: {d}"
        print(f"harness vs ../shared/parity {case}: maps within {worst['maps']:.1e} of max, keypoints within {worst['px']:.1e} px, descriptor cosine >= {worst['cos']:.6f}")


def yaml_config(ref, path):
    """A yacs file over the reference's defaults, lowered, as its build() reads it."""
    return ref.rdd._resolve_build_config(config_file=str(path))


def make_image(out):
    photo = Image.open(REPO / "fixtures/training-photos/chelsea.png").convert("RGB")
    w, h = photo.size
    crop_w = min(w, h * 4 // 3)
    left = (w - crop_w) // 2
    photo = photo.crop((left, 0, left + crop_w, crop_w * 3 // 4)).resize(IMAGE_SIZE, Image.Resampling.LANCZOS)
    path = out / f"image_{IMAGE_NAME}.png"
    photo.save(path, optimize=True)
    return read_image(path)


def fnv1a64(path):
    """64-bit FNV-1a of a file's bytes (the crate's `fnv::fnv1a`): the test
    tells a stale fixture from a parity failure when the built-in model changes."""
    h = 0xCBF29CE484222325
    for b in Path(path).read_bytes():
        h = ((h ^ b) * 0x100000001B3) & 0xFFFFFFFFFFFFFFFF
    return format(h, "016x")


def save(out, case, tensors, metadata):
    # One metadata key: safetensors writes several in no fixed order.
    fixture = json.dumps({"case": case, **metadata, "made_by": "scripts/make_parity_fixtures.py"}, sort_keys=True)
    save_file(tensors, out / f"{case}.expected.safetensors", metadata={"fixture": fixture})
    n = {k.split(".", 1)[1]: tuple(v.shape) for k, v in tensors.items()}
    print(f"{case}: {n['keypoints'][0]} keypoints, {n['keypoints_dense'][0]} dense points, preprocessed {n['preprocessed']}")


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("reference_src")
    parser.add_argument("out_dir")
    parser.add_argument("--shared", default=str(REPO.parent / "shared/parity"))
    args = parser.parse_args()
    ref = load_reference(args.reference_src)
    shared, out = Path(args.shared), Path(args.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if (shared / "v2_mini.ckpt.pth").exists():
        verify_against_shared(ref, shared)
    image = make_image(out)

    builtin = REPO / "fixtures/parity/builtin_v2.safetensors"
    with safe_open(builtin, "pt") as f:
        config = json.loads(f.metadata()["rdd_model_config"])
    model, resolved = build(ref, config, load_file(builtin))
    tensors, _ = outputs(ref, model, image, IMAGE_NAME)
    save(out, "builtin_v2", tensors, {"weights": "fixtures/parity/builtin_v2.safetensors", "weights_fnv1a64": fnv1a64(builtin), "model_config": resolved})

    if (shared / "cvpr_mini.pth").exists():
        state = torch.load(shared / "cvpr_mini.pth", map_location="cpu")
        (out / "cvpr_tiny.yaml").write_text((shared / "cvpr_mini.yaml").read_text())
    else:  # a fresh clone: the committed f16 weights (rounding them again changes nothing)
        state = load_file(REPO / "fixtures/parity/cvpr_tiny.safetensors")
        (out / "cvpr_tiny.yaml").write_text((REPO / "fixtures/parity/cvpr_tiny.yaml").read_text())
    rounded = {k: (v.half() if v.is_floating_point() else v) for k, v in state.items() if not k.endswith("num_batches_tracked")}
    save_file({k: v.contiguous() for k, v in rounded.items()}, out / "cvpr_tiny.safetensors", metadata={"source": "cvpr_mini.pth rounded to f16"})
    config = yaml_config(ref, out / "cvpr_tiny.yaml")
    model, resolved = build(ref, config, {k: v.float() for k, v in rounded.items()})
    tensors, _ = outputs(ref, model, image, IMAGE_NAME)
    save(out, "cvpr_tiny", tensors, {"weights": "cvpr_tiny.safetensors (f16, computed in f32)", "model_config": resolved})


if __name__ == "__main__":
    main()
