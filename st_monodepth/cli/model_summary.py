"""Parameter counts and forward FLOPs of the combined / separate network.

    st-model-summary --arch combined|separate --height H --width W \\
        [--config NAME_OR_PATH] [--set model.key=value ...] [--profile] [--json] [--layers]
        [--plot DIR]

Parameters are counted on the built Keras model; FLOPs analytically from the layer shapes
(--profile cross-checks them with tf.profiler on the traced depth graph). H and W default to
the config's data.height / data.width. ``heads`` includes the combined arch's ``motion_code``
1x1 conv (also listed alone); ``fc_input_width`` is what the first layer of each FC group
reads (with ``model.motion_features=flatten`` it depends on H and W).

--layers adds Keras' per-layer table (name, output shape, parameters, inputs) of the
functional ``depth_net`` and ``motion_net``, wired at H x W so the shapes are concrete (the
model's own ``depth_net`` takes any size divisible by 2**num_blocks); with --json, the same
rows as lists. --plot DIR writes DIR/depth_net.png and DIR/motion_net.png with
keras.utils.plot_model (needs pydot and Graphviz's ``dot``).
"""
from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

from ..config import ARCHS
from . import add_config_args, load_config, run_main


def summarise(cfg, height: int | None, width: int | None,
              profile: bool = False) -> tuple[dict, object]:
    """The summary dict (what --json prints) and the model it was counted on."""
    from st_monodepth.model import (build_model, count_parameters, flops_breakdown,
                                    motion_feature_width, profiled_flops)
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
    return out, model


def static_nets(model, height: int, width: int) -> list:
    """``depth_net`` and ``motion_net`` wired on the model's layers at ``height x width``."""
    return [model.wire_depth_net(height, width), model.wire_motion_net(height, width)]


def layer_table(net, line_length: int = 132) -> str:
    """``net.summary()`` as text, every column kept."""
    chunks = []
    # Keras prints the table with rich, which cuts it at the console width (80 columns when
    # the output is piped) however wide the table is asked to be.
    previous = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = str(line_length + 4)
    try:
        net.summary(line_length=line_length, print_fn=lambda text, **_: chunks.append(text))
    finally:
        if previous is None:
            del os.environ["COLUMNS"]
        else:
            os.environ["COLUMNS"] = previous
    return "\n".join(chunks)


def layer_rows(net) -> list[dict]:
    """One row per layer: name, type, output shape(s) in this net, parameters."""
    # A layer shared by several graphs has one node per use; ``layer.output`` is its first
    # (the any-size depth_net's), so take the node of this net, as Keras' summary does.
    nodes = [node for depth in net._nodes_by_depth.values() for node in depth]

    def shape(layer):
        outs = next(node.outputs for node in nodes if node.operation is layer)
        shapes = [list(o.shape) for o in outs]
        return shapes[0] if len(shapes) == 1 else shapes
    return [{"name": layer.name, "type": type(layer).__name__, "output_shape": shape(layer),
             "params": layer.count_params()} for layer in net.layers]


def plot(nets, out_dir: str | os.PathLike) -> list[Path]:
    """keras.utils.plot_model of each net (layer names and types), one PNG each.

    Shapes are left out: a layer shared by several graphs is drawn with the shapes of its
    first use, which is the any-size depth_net (None spatial sizes) -- the tables have them."""
    import keras
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for net in nets:
        path = out_dir / f"{net.name}.png"
        keras.utils.plot_model(net, to_file=str(path), show_shapes=False,
                               show_layer_names=True, dpi=60)
        paths.append(path)
    return paths


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--arch", choices=ARCHS,
                   help="architecture (default: the config's model.arch)")
    p.add_argument("--height", type=int, help="input height (default: data.height)")
    p.add_argument("--width", type=int, help="input width (default: data.width)")
    p.add_argument("--profile", action="store_true",
                   help="also count FLOPs with tf.profiler (cross-check)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--layers", action="store_true",
                   help="also print the per-layer tables of depth_net and motion_net")
    p.add_argument("--plot", metavar="DIR", help="write depth_net.png and motion_net.png")
    add_config_args(p)
    args = p.parse_args(argv)
    cfg = load_config(args, flags={"arch": "model.arch"})
    summary, model = summarise(cfg, args.height, args.width, args.profile)
    nets = static_nets(model, summary["height"], summary["width"]) \
        if args.layers or args.plot else []
    if args.plot:
        for path in plot(nets, args.plot):
            print(f"wrote {path}")
    if args.json:
        if args.layers:
            summary["layers"] = {net.name: layer_rows(net) for net in nets}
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
    if args.layers:
        for net in nets:
            print()
            print(layer_table(net))


if __name__ == "__main__":
    run_main(main)
