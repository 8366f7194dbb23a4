#!/usr/bin/env python3
"""Parameter counts and forward FLOPs of the combined / separate network.

    python tools/model_summary.py --arch combined|separate --height H --width W \\
        [--config NAME_OR_PATH] [--set model.key=value ...] [--profile] [--json]

Parameters are counted on the built Keras model; FLOPs analytically from the layer shapes
(--profile cross-checks them with tf.profiler on the traced depth graph). H and W default to
the config's data.height / data.width. ``heads`` includes the combined arch's ``motion_code``
1x1 conv (also listed alone); ``fc_input_width`` is what the first layer of each FC group
reads (with ``model.motion_features=flatten`` it depends on H and W).
"""
from __future__ import annotations

import argparse
import json

from _cli import add_config_args, load_config, run_main


def summarise(cfg, arch: str | None, height: int | None, width: int | None,
              profile: bool = False) -> dict:
    """The summary dict (what --json prints)."""
    from st_monodepth.model import (build_model, count_parameters, flops_breakdown,
                                    motion_feature_width, profiled_flops)
    if arch:
        cfg.model.arch = arch
    height = height or cfg.data.height
    width = width or cfg.data.width
    model = build_model(cfg.model, height, width, seed=cfg.train.seed)
    params = count_parameters(model)
    flops = flops_breakdown(cfg.model, height, width)
    out = {"arch": cfg.model.arch, "height": height, "width": width,
           "params_total": params["total"], "encoder": params["encoder"],
           "decoder": params["decoder"], "heads": params["heads"]}
    if cfg.model.arch == "separate":
        out["pose_cnn"] = params["pose_cnn"]
        out["motion_features"] = "pose_cnn+gap"
    else:
        out["motion_features"] = cfg.model.motion_features
        if params["motion_code"]:
            out["motion_code"] = params["motion_code"]      # included in heads
    out["fc_input_width"] = motion_feature_width(cfg.model, height, width)
    out.update({"gflops_per_image": round(flops["depth_per_image"], 4),
                "gflops_encoder": round(flops["encoder"], 4),
                "gflops_decoder": round(flops["decoder"], 4),
                "gflops_motion_per_pair": round(flops["motion_per_pair"], 4)})
    if profile:
        counted = profiled_flops(model, height, width)
        out["profiler_gflops_per_image"] = round(sum(counted.values()) / 1e9, 4)
        out["profiler_gflops_by_op"] = {k: round(v / 1e9, 6) for k, v in sorted(counted.items())}
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--arch", choices=("combined", "separate"),
                   help="architecture (default: the config's model.arch)")
    p.add_argument("--height", type=int, help="input height (default: data.height)")
    p.add_argument("--width", type=int, help="input width (default: data.width)")
    p.add_argument("--profile", action="store_true",
                   help="also count FLOPs with tf.profiler (cross-check)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    add_config_args(p)
    args = p.parse_args(argv)
    summary = summarise(load_config(args), args.arch, args.height, args.width, args.profile)
    if args.json:
        print(json.dumps(summary, indent=2))
        return
    print(f"{summary['arch']} network at {summary['height']}x{summary['width']}")
    for key in ("params_total", "encoder", "decoder", "pose_cnn", "heads"):
        if key in summary:
            print(f"  {key:<14} {summary[key]:>12,d} parameters")
    if "motion_code" in summary:
        print(f"  {'(motion_code)':<14} {summary['motion_code']:>12,d} parameters (in heads)")
    print(f"  FC input       {summary['fc_input_width']:>12,d} features "
          f"({summary['motion_features']})")
    print(f"  depth forward  {summary['gflops_per_image']:>12.3f} GFLOP per image "
          f"(encoder {summary['gflops_encoder']:.3f}, decoder {summary['gflops_decoder']:.3f})")
    print(f"  motion         {summary['gflops_motion_per_pair']:>12.3f} GFLOP per (t, t') pair")
    if "profiler_gflops_per_image" in summary:
        print(f"  tf.profiler    {summary['profiler_gflops_per_image']:>12.3f} GFLOP per image")


if __name__ == "__main__":
    run_main(main)
