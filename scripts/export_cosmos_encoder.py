#!/usr/bin/env python3
"""Export a Cosmos continuous image tokenizer encoder (TorchScript `encoder.jit`) to ONNX.

Run it where you have NVIDIA's Cosmos-Tokenizer CI8x8 or CI16x16 `encoder.jit` (wmwatch ships
no Cosmos weights). It writes a fixed-shape ONNX encoder that wmwatch loads unchanged: one
input "image" [B,3,H,W] float32 RGB in [-1, 1], one output "latent" [B,16,H/f,W/f] float32
(f = 8 or 16). If the jit returns a tuple, the latent (the first 4-D output with 16 channels,
or --output-index) is kept and the rest dropped.

Why a plain torch.onnx.export fails: Cosmos's Haar-wavelet patcher builds its kernels inside
forward from the input's shape (`g = x.shape[1]`, kernels `.repeat(g, 1, 1)`, grouped
convolutions with `groups=g`). In the scripted graph `g` is a run-time value, and ONNX needs
`groups` as a constant, so the exporter stops with "Expected node type 'onnx::Constant' for
argument 'groups' of node 'conv2d'" (`--plain` shows it). This script specialises the
TorchScript graph to the one input shape first, as a trace would: it freezes the module
(weights become constants), runs the graph once on an example of the fixed shape to read the
value of every shape query (aten::size, aten::dim, aten::numel), replaces each query by that
constant and constant-folds, so the kernels, `groups` and the pads become constants. The
specialised graph then exports with the TorchScript exporter (dynamo=False; torch.export cannot
take a ScriptModule).

After export it runs onnx.checker and compares ONNX Runtime with the torch output on random
inputs, printing the max abs difference, and fails if it exceeds the tolerance.

Usage:
  export_cosmos_encoder.py --jit Cosmos-Tokenizer-CI8x8/encoder.jit --height 128 --width 128 \\
      --out models/cosmos-ci8x8-128.onnx [--batch 1|N|dynamic]
Then check it with wmwatch's own loader:
  cargo run -p wmwatch-encoder --example check_encoder -- models/cosmos-ci8x8-128.onnx --height 128 --width 128

Needs torch, onnx and onnxruntime (scripts/test_cosmos_export.sh makes such a venv).
"""

import argparse
import hashlib
import os
import sys
import warnings

import numpy as np
import onnx
import onnxruntime
import torch

PRODUCER = "wmwatch scripts/export_cosmos_encoder.py"
LATENT_CHANNELS = 16
SHAPE_QUERIES = ("aten::size", "aten::dim", "aten::numel")


def fail(message):
    print(f"export_cosmos_encoder: {message}", file=sys.stderr)
    sys.exit(1)


def outputs_of(result):
    """The jit's outputs as a list of tensors (a tensor, or a tuple/list of them)."""
    if isinstance(result, torch.Tensor):
        return [result]
    if isinstance(result, (tuple, list)):
        return list(result)
    fail(f"the encoder returned {type(result).__name__}, expected a tensor or a tuple of tensors")


def pick_latent(outputs, index):
    if index is not None:
        if not 0 <= index < len(outputs):
            fail(f"--output-index {index}: the encoder has {len(outputs)} outputs")
        return index
    for i, out in enumerate(outputs):
        if isinstance(out, torch.Tensor) and out.dim() == 4 and out.shape[1] == LATENT_CHANNELS:
            return i
    shapes = [list(o.shape) if isinstance(o, torch.Tensor) else type(o).__name__ for o in outputs]
    fail(f"no output is a [B,{LATENT_CHANNELS},h,w] latent: {shapes}; pick one with --output-index")


def shape_queries(graph):
    return [n for n in graph.nodes() if n.kind() in SHAPE_QUERIES]


def specialise(module, example):
    """A TorchScript function equal to `module` on inputs of `example`'s shape, with every shape
    query replaced by its value for that shape and the graph constant-folded."""
    frozen = torch.jit.freeze(module.eval())
    graph = frozen.graph.copy()
    self_input = list(graph.inputs())[0]
    if self_input.uses():
        fail("the frozen module still reads its own attributes at run time; cannot specialise it")
    graph.eraseInput(0)
    torch._C._jit_pass_inline(graph)
    for _ in range(32):
        queries = shape_queries(graph)
        if not queries:
            break
        # Measure: a copy of the graph that returns the value of every query.
        probe = graph.copy()
        probe_queries = shape_queries(probe)
        for i in reversed(range(len(list(probe.outputs())))):
            probe.eraseOutput(i)
        for node in probe_queries:
            probe.registerOutput(node.output())
        probe.makeMultiOutputIntoTuple()
        with torch.no_grad():
            values = torch._C._create_function_from_graph("probe", probe)(example)
        if len(probe_queries) == 1:
            values = (values,)
        for node, value in zip(queries, values):
            with graph.insert_point_guard(node):
                constant = graph.insertConstant(value)
            node.output().replaceAllUsesWith(constant)
            node.destroy()
        torch._C._jit_pass_constant_propagation(graph)
        torch._C._jit_pass_peephole(graph, False)
        torch._C._jit_pass_dce(graph)
    nested = [n for n in graph.findAllNodes("aten::size", True)]
    if nested:
        print(f"warning: {len(nested)} shape queries inside loops or branches stay dynamic",
              file=sys.stderr)
    return torch._C._create_function_from_graph("forward", graph)


def set_shape(value_info, dims):
    shape = value_info.type.tensor_type.shape
    del shape.dim[:]
    for d in dims:
        dim = shape.dim.add()
        if isinstance(d, str):
            dim.dim_param = d
        else:
            dim.dim_value = d


def keep_only_latent(model, latent_name, in_dims, out_dims):
    """Drops every output but the latent, renames input/output to image/latent, fixes shapes."""
    model = onnx.utils.Extractor(model).extract_model([model.graph.input[0].name], [latent_name])
    old_in = model.graph.input[0].name
    for node in model.graph.node:
        node.input[:] = ["image" if n == old_in else n for n in node.input]
        node.output[:] = ["latent" if n == latent_name else n for n in node.output]
    model.graph.input[0].name = "image"
    model.graph.output[0].name = "latent"
    set_shape(model.graph.input[0], in_dims)
    set_shape(model.graph.output[0], out_dims)
    del model.graph.value_info[:]
    return model


def compare(path, module, latent_index, batch, height, width, seed, atol, rtol):
    session = onnxruntime.InferenceSession(path, providers=["CPUExecutionProvider"])
    generator = torch.Generator().manual_seed(seed)
    worst = 0.0
    for trial in range(2):
        x = torch.rand(batch, 3, height, width, generator=generator) * 2 - 1
        if trial == 1:
            x = x.clamp(-1, 1).sign() * x.abs().sqrt()  # a second, differently shaped signal
        with torch.no_grad():
            expected = outputs_of(module(x))[latent_index].float().numpy()
        (found,) = session.run(None, {"image": x.numpy()})
        if found.shape != expected.shape:
            fail(f"ONNX Runtime gave a latent of shape {found.shape}, torch {expected.shape}")
        diff = float(np.abs(found - expected).max())
        scale = float(np.abs(expected).max())
        print(f"batch {batch}, trial {trial}: max |onnxruntime - torch| = {diff:.3e} "
              f"(latent max |z| = {scale:.3f})")
        if diff > atol + rtol * scale:
            fail(f"ONNX Runtime and torch differ by {diff:.3e} > {atol} + {rtol} * {scale:.3f}")
        worst = max(worst, diff)
    return worst


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter,
                                     epilog="\n".join(__doc__.splitlines()[1:]))
    parser.add_argument("--jit", required=True, help="the Cosmos-Tokenizer encoder.jit")
    parser.add_argument("--out", required=True, help="the ONNX file to write")
    parser.add_argument("--height", type=int, required=True, help="input height (multiple of 16)")
    parser.add_argument("--width", type=int, required=True, help="input width (multiple of 16)")
    parser.add_argument("--batch", default="1",
                        help="fixed batch N (default 1), or 'dynamic' for a symbolic batch dim")
    parser.add_argument("--opset", type=int, default=17, help="ONNX opset (default 17)")
    parser.add_argument("--output-index", type=int,
                        help="which output of a tuple is the latent (default: the first 4-D one "
                             f"with {LATENT_CHANNELS} channels)")
    parser.add_argument("--atol", type=float, default=1e-4, help="absolute tolerance vs torch")
    parser.add_argument("--rtol", type=float, default=1e-4,
                        help="tolerance relative to the largest latent value")
    parser.add_argument("--plain", action="store_true",
                        help="only try a plain torch.onnx.export (no specialisation) and report")
    args = parser.parse_args()

    if args.height % 16 or args.width % 16 or args.height <= 0 or args.width <= 0:
        fail(f"--height and --width must be positive multiples of 16, got {args.height}x{args.width}")
    dynamic = args.batch == "dynamic"
    try:
        batch = 1 if dynamic else int(args.batch)
    except ValueError:
        fail(f"--batch must be a number or 'dynamic', got {args.batch!r}")
    if batch < 1:
        fail("--batch must be at least 1")
    if not os.path.isfile(args.jit):
        fail(f"{args.jit} does not exist")

    warnings.filterwarnings("ignore", category=FutureWarning)
    warnings.filterwarnings("ignore", category=DeprecationWarning)
    warnings.filterwarnings("ignore", category=UserWarning, module=r"torch\.")
    module = torch.jit.load(args.jit, map_location="cpu").float().eval()
    example = torch.rand(batch, 3, args.height, args.width,
                         generator=torch.Generator().manual_seed(0)) * 2 - 1
    with torch.no_grad():
        outputs = outputs_of(module(example))
    index = pick_latent(outputs, args.output_index)
    latent = outputs[index]
    _, channels, h, w = latent.shape
    if args.height % h or args.width % w or args.height // h != args.width // w:
        fail(f"the latent is {h}x{w} for a {args.height}x{args.width} input: no single factor")
    factor = args.height // h
    print(f"{args.jit}: [{batch}, 3, {args.height}, {args.width}] -> output {index} "
          f"{list(latent.shape)} (downsampling {factor}) of {len(outputs)}")

    names = [f"output_{i}" for i in range(len(outputs))]
    dynamic_axes = None
    if dynamic:
        dynamic_axes = {"image": {0: "batch"}, names[index]: {0: "batch"}}
    tmp = args.out + ".tmp"
    if args.plain:
        try:
            torch.onnx.export(module, (example,), tmp, dynamo=False, input_names=["image"],
                              output_names=names, opset_version=args.opset)
        except Exception as e:  # the failure this script exists to work around
            first = str(e).strip().splitlines()[0]
            fail(f"plain export failed: {type(e).__name__}: {first}")
        print("plain export succeeded")
        os.replace(tmp, args.out)
        return 0

    function = specialise(module, example)
    with torch.no_grad():
        check = outputs_of(function(example))[index]
    if not torch.equal(check, latent):
        fail("the specialised graph does not reproduce the encoder on the example input")
    torch.onnx.export(function, (example,), tmp, dynamo=False, input_names=["image"],
                      output_names=names, opset_version=args.opset, dynamic_axes=dynamic_axes,
                      do_constant_folding=True)
    model = onnx.load(tmp)
    os.remove(tmp)
    b = "batch" if dynamic else batch
    model = keep_only_latent(model, names[index], [b, 3, args.height, args.width],
                             [b, channels, h, w])
    with open(args.jit, "rb") as f:
        digest = hashlib.sha256(f.read()).hexdigest()
    model.producer_name = PRODUCER
    model.producer_version = "1"
    del model.metadata_props[:]
    for key, value in [("source", os.path.basename(args.jit)), ("source_sha256", digest),
                       ("downsample", str(factor))]:
        model.metadata_props.add(key=key, value=value)
    onnx.checker.check_model(model, full_check=True)
    onnx.save(model, args.out)
    print(f"onnx.checker: ok ({len(model.graph.node)} nodes, opset {args.opset})")

    worst = compare(args.out, module, index, batch, args.height, args.width, 1, args.atol, args.rtol)
    if dynamic:
        worst = max(worst, compare(args.out, module, index, 3, args.height, args.width, 2,
                                   args.atol, args.rtol))
    print(f"wrote {args.out}: image [{b}, 3, {args.height}, {args.width}] -> latent "
          f"[{b}, {channels}, {h}, {w}], max abs diff vs torch {worst:.3e}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
