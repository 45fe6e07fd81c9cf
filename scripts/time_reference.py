"""Time the official RDD implementation's extract() on CPU, for a side-by-side
comparison with `rdd-colmap features` (README, Speed).

Random init, the reference's default (v2) configuration, nothing downloaded.
Needs a checkout of github.com/xtcpete/rdd (not part of this repository) and a
Python with torch, torchvision, timm, yacs, pillow and numpy:
  /usr/bin/time -f "%e s %M KB" python scripts/time_reference.py --reference RDD_CHECKOUT [--image IMG] [--runs N]
On CPU the reference has no compiled deformable-attention op; its own
pure-PyTorch fallback (ms_deform_attn_core_pytorch) runs.
"""
import os
import sys
import time
import argparse

T_PROC0 = time.perf_counter()

# Never touch the network: no hub / HF downloads at run time.
os.environ.setdefault("HF_HUB_OFFLINE", "1")

import warnings
warnings.filterwarnings("ignore")  # CUDA-extension-missing warning, meshgrid indexing warning

import numpy as np
from PIL import Image
import torch
import torch.hub

def _no_download(*a, **k):
    raise RuntimeError("download attempted (pretrained weights) - refusing")
torch.hub.load_state_dict_from_url = _no_download
torch.hub.download_url_to_file = _no_download

ap = argparse.ArgumentParser()
ap.add_argument("--reference", required=True, help="checkout of github.com/xtcpete/rdd")
ap.add_argument("--image", default=os.path.join(os.path.dirname(__file__), "../../shared/images/strecha/fountain-P11/images/0000.jpg"))
ap.add_argument("--warmup", type=int, default=0)
ap.add_argument("--runs", type=int, default=1)
ap.add_argument("--threads", type=int, default=2)
args = ap.parse_args()

sys.path.insert(0, args.reference)
from src.RDD import build                      # noqa: E402
from src.config.default import get_cfg_defaults  # noqa: E402
from src.utils.misc import lower_config         # noqa: E402
import src.models.ops.modules.ms_deform_attn as msda_mod  # noqa: E402

IMG = args.image

torch.set_num_threads(args.threads)
torch.manual_seed(0)

# ---- model: reference default config, only pretrain_backbone switched off ----
cfg = lower_config(get_cfg_defaults())["rdd"]
cfg["descriptor"]["pretrain_backbone"] = False   # random init, no convnext download
cfg["top_k"] = 4096
t0 = time.perf_counter()
model = build(cfg)            # no weights -> random init
model.eval()                  # NB: RDD.eval() returns None; also sets SoftDetect(top_k, thr)
t_build = time.perf_counter() - t0
n_params = sum(p.numel() for p in model.parameters())

# ---- image: hloc ImageDataset(resize_max=1024, resize_force=True) style ----
img = Image.open(IMG).convert("RGB")
w0, h0 = img.size
scale = 1024 / max(w0, h0)
new = (int(round(w0 * scale)), int(round(h0 * scale)))   # (1024, 683)
img = img.resize(new, Image.BOX)   # hloc uses cv2 INTER_AREA; BOX is PIL's area filter
x = torch.from_numpy(np.asarray(img, dtype=np.float32).transpose(2, 0, 1) / 255.0)[None]

# ---- timing hooks (accumulate per extract call) ----
acc = {}
def add_timer(mod, name):
    def pre(m, inp):
        m._t0 = time.perf_counter()
    def post(m, inp, out):
        acc[name] = acc.get(name, 0.0) + time.perf_counter() - m._t0
    mod.register_forward_pre_hook(pre)
    mod.register_forward_hook(post)

add_timer(model.detector, "detector")
add_timer(model.descriptor, "descriptor (total)")
add_timer(model.descriptor.backbone, "  backbone convnext + pos-enc")
add_timer(model.descriptor.transformer, "  deformable transformer (total)")
add_timer(model.descriptor.transformer.encoder, "    encoder (4 layers)")
add_timer(model.descriptor.matchibility_head, "  matchibility head")
add_timer(model.softdetect, "softdetect (DKD)")
add_timer(model.interpolator, "descriptor sampling (bicubic)")

_core = msda_mod.ms_deform_attn_core_pytorch
def _timed_core(*a, **k):
    t = time.perf_counter()
    r = _core(*a, **k)
    acc["      msdeform core (grid_sample)"] = acc.get("      msdeform core (grid_sample)", 0.0) + time.perf_counter() - t
    return r
msda_mod.ms_deform_attn_core_pytorch = _timed_core

print(f"torch {torch.__version__}, threads={torch.get_num_threads()}, params={n_params/1e6:.2f} M, build {t_build:.2f} s")
print(f"image {w0}x{h0} -> {new[0]}x{new[1]} (extract() crops/resizes to multiple of 32: "
      f"{(new[0]//32)*32}x{(new[1]//32)*32})")

with torch.no_grad():
    for i in range(args.warmup):
        model.extract(x)
    times = []
    for i in range(args.runs):
        acc.clear()
        t = time.perf_counter()
        out = model.extract(x)
        times.append(time.perf_counter() - t)

o = out[0]
print(f"extract(): {' '.join(f'{t:.3f}' for t in times)} s  (min {min(times):.3f} s, warmup={args.warmup})")
print(f"keypoints: {o['keypoints'].shape[0]}, descriptors {tuple(o['descriptors'].shape)}, "
      f"finite={bool(torch.isfinite(o['descriptors']).all())}")
print("breakdown of last extract() call:")
for k, v in acc.items():
    print(f"  {k:38s} {v:7.3f} s")
print(f"python process wall so far: {time.perf_counter() - T_PROC0:.2f} s")
