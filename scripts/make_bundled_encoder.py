#!/usr/bin/env python3
"""Write wmwatch's bundled image encoder: a fixed 8x8 block DCT of YCbCr, as one ONNX Conv.

The bundled encoder honours the same contract as the Cosmos encoders wmwatch runs
(crates/ml/encoder): input [B,3,H,W] float32 RGB in [-1, 1], output [B,16,H/8,W/8] float32.
It is no learned model and has no weights to download; models/README.md says what it is and
why it stands in for Cosmos.

The transform, per 8x8 pixel block:
  1. colour: BT.601 full-range RGB -> YCbCr, applied to the [-1, 1] signal. On that scale the
     8-bit offsets vanish: mid-grey is 0 for Y (the JPEG level shift) and the chroma
     mid-point (128 of 255) is 0 for Cb and Cr, so all three lie in [-1, 1] and no bias is
     needed.
  2. an orthonormal 2-D DCT-II of each 8x8 block of Y, Cb and Cr;
  3. keep the lowest frequencies in JPEG zig-zag order: the first 10 of Y and the first 3 of
     Cb and of Cr, 16 channels in the order Y0..Y9, Cb0..Cb2, Cr0..Cr2.
All three steps are linear, so they fold into one Conv (3 -> 16 channels, kernel 8, stride 8)
whose weight[o, c, ky, kx] = colour[component(o), c] * basis[u(o), v(o)][ky, kx].

The output is deterministic: the same bytes on every run (fixed producer name and version,
no timestamps, no doc strings that vary). The encoder tests rebuild the models with this
script and compare them with the committed files byte for byte.

Usage:
  scripts/make_bundled_encoder.py                 # writes models/bundled-dct8-{128,96}.onnx
  scripts/make_bundled_encoder.py --out DIR       # same files into DIR
  scripts/make_bundled_encoder.py --fixtures DIR  # also the malformed test models (see below)
"""

import argparse
import math
import os
import sys

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

PRODUCER = "wmwatch scripts/make_bundled_encoder.py"
PRODUCER_VERSION = "1"
# Opset 17 and IR 8: old enough for every ONNX Runtime wmwatch supports, new enough for all
# the operators used here.
OPSET = 17
IR_VERSION = 8

BLOCK = 8
SIZES = (128, 96)

# BT.601 full-range RGB -> YCbCr (rows Y, Cb, Cr), as in JPEG (JFIF).
COLOUR = np.array(
    [
        [0.299, 0.587, 0.114],
        [-0.168736, -0.331264, 0.5],
        [0.5, -0.418688, -0.081312],
    ],
    dtype=np.float64,
)

# (component, number of zig-zag coefficients kept): 10 + 3 + 3 = 16 channels.
KEPT = ((0, 10), (1, 3), (2, 3))


def zigzag(n):
    """(u, v) frequency pairs of an n x n block in JPEG zig-zag order (u vertical, v horizontal)."""
    order = []
    for s in range(2 * n - 1):
        diagonal = [(u, s - u) for u in range(n) if 0 <= s - u < n]
        # Even anti-diagonals run bottom-left to top-right (u falling), odd ones the other way.
        order.extend(reversed(diagonal) if s % 2 == 0 else diagonal)
    return order


def dct_basis(u, v, n=BLOCK):
    """Orthonormal DCT-II basis image for frequency (u, v): rows are y, columns are x."""
    def alpha(k):
        return math.sqrt(1.0 / n) if k == 0 else math.sqrt(2.0 / n)

    basis = np.empty((n, n), dtype=np.float64)
    for y in range(n):
        for x in range(n):
            basis[y, x] = (
                alpha(u)
                * alpha(v)
                * math.cos((2 * y + 1) * u * math.pi / (2 * n))
                * math.cos((2 * x + 1) * v * math.pi / (2 * n))
            )
    return basis


def conv_weight():
    """The [16, 3, 8, 8] weight of the fused colour transform and block DCT."""
    order = zigzag(BLOCK)
    kernels = []
    for component, count in KEPT:
        for u, v in order[:count]:
            basis = dct_basis(u, v)
            kernels.append(np.stack([COLOUR[component, c] * basis for c in range(3)]))
    return np.stack(kernels).astype(np.float32)


def model_bytes(graph):
    model = helper.make_model(
        graph,
        producer_name=PRODUCER,
        producer_version=PRODUCER_VERSION,
        opset_imports=[helper.make_opsetid("", OPSET)],
    )
    model.ir_version = IR_VERSION
    onnx.checker.check_model(model, full_check=True)
    return model.SerializeToString(deterministic=True)


def bundled_encoder(size):
    """The bundled encoder for a size x size input: input "image", output "latent"."""
    latent = size // BLOCK
    weight = numpy_helper.from_array(conv_weight(), name="ycbcr_dct8_weight")
    node = helper.make_node(
        "Conv",
        ["image", "ycbcr_dct8_weight"],
        ["latent"],
        name="ycbcr_dct8",
        kernel_shape=[BLOCK, BLOCK],
        strides=[BLOCK, BLOCK],
    )
    graph = helper.make_graph(
        [node],
        f"bundled_dct8_{size}",
        [helper.make_tensor_value_info("image", TensorProto.FLOAT, ["batch", 3, size, size])],
        [helper.make_tensor_value_info("latent", TensorProto.FLOAT, ["batch", 16, latent, latent])],
        initializer=[weight],
    )
    return model_bytes(graph)


def pooled_model(name, in_channels, out_channels, size=128, pool=BLOCK, dtype=TensorProto.FLOAT,
                 input_shape=None, extra_input=False, out_dtype=TensorProto.FLOAT, batch="batch"):
    """A tiny stand-in model (average pool then a 1x1 conv) for the loader's error tests."""
    nodes = []
    source = "image"
    if dtype != TensorProto.FLOAT:
        nodes.append(helper.make_node("Cast", ["image"], ["image_f32"], to=TensorProto.FLOAT))
        source = "image_f32"
    if input_shape is not None and len(input_shape) == 3:
        axes = numpy_helper.from_array(np.array([0], dtype=np.int64), name="axes")
        nodes.append(helper.make_node("Unsqueeze", [source, "axes"], ["image_4d"]))
        source = "image_4d"
    nodes.append(helper.make_node("AveragePool", [source], ["pooled"], kernel_shape=[pool, pool],
                                  strides=[pool, pool]))
    weight = np.full((out_channels, in_channels, 1, 1), 1.0 / in_channels, dtype=np.float32)
    out = "latent_pre" if extra_input or out_dtype != TensorProto.FLOAT else "latent"
    nodes.append(helper.make_node("Conv", ["pooled", "w"], [out]))
    initializers = [numpy_helper.from_array(weight, name="w")]
    if input_shape is not None and len(input_shape) == 3:
        initializers.append(axes)
    latent = size // pool
    if input_shape is not None and len(input_shape) == 3:
        batch = 1
    out_shape = [batch, out_channels, latent, latent]
    inputs = [helper.make_tensor_value_info(
        "image", dtype, input_shape or [batch, in_channels, size, size])]
    if extra_input:
        inputs.append(helper.make_tensor_value_info("offset", TensorProto.FLOAT, out_shape))
        nodes.append(helper.make_node("Add", ["latent_pre", "offset"], ["latent"]))
    if out_dtype != TensorProto.FLOAT:
        nodes.append(helper.make_node("Cast", ["latent_pre"], ["latent"], to=out_dtype))
    graph = helper.make_graph(
        nodes,
        name,
        inputs,
        [helper.make_tensor_value_info("latent", out_dtype, out_shape)],
        initializer=initializers,
    )
    return model_bytes(graph)


def fixtures():
    """Malformed encoders for crates/ml/encoder/tests/fixtures (each well under 1 KB)."""
    return {
        "wrong-input-channels.onnx": pooled_model("wrong_input_channels", 1, 16),
        "wrong-output-channels.onnx": pooled_model("wrong_output_channels", 3, 8),
        "wrong-input-type.onnx": pooled_model("wrong_input_type", 3, 16, dtype=TensorProto.DOUBLE),
        "wrong-input-rank.onnx": pooled_model("wrong_input_rank", 3, 16, input_shape=[3, 128, 128]),
        "two-inputs.onnx": pooled_model("two_inputs", 3, 16, extra_input=True),
        "wrong-output-type.onnx": pooled_model("wrong_output_type", 3, 16, out_dtype=TensorProto.DOUBLE),
        "fixed-batch-2-pool8.onnx": pooled_model("fixed_batch_2_pool8", 3, 16, batch=2),
        "wrong-downsample.onnx": pooled_model("wrong_downsample", 3, 16, pool=4),
        "dynamic-size-pool8.onnx": dynamic_size_model(),
    }


def dynamic_size_model():
    """A 3 -> 16 channel, 8x downsampling model with dynamic batch, height and width."""
    weight = np.full((16, 3, 1, 1), 1.0 / 3.0, dtype=np.float32)
    nodes = [
        helper.make_node("AveragePool", ["image"], ["pooled"], kernel_shape=[8, 8], strides=[8, 8]),
        helper.make_node("Conv", ["pooled", "w"], ["latent"]),
    ]
    graph = helper.make_graph(
        nodes,
        "dynamic_size_pool8",
        [helper.make_tensor_value_info("image", TensorProto.FLOAT, ["batch", 3, "height", "width"])],
        [helper.make_tensor_value_info("latent", TensorProto.FLOAT, ["batch", 16, None, None])],
        initializer=[numpy_helper.from_array(weight, name="w")],
    )
    return model_bytes(graph)


def write(directory, name, data):
    os.makedirs(directory, exist_ok=True)
    path = os.path.join(directory, name)
    with open(path, "wb") as f:
        f.write(data)
    print(f"wrote {path} ({len(data)} bytes)")


def main():
    root = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=os.path.join(root, "models"),
                        help="folder for bundled-dct8-{128,96}.onnx (default: models/)")
    parser.add_argument("--fixtures", help="also write the malformed test models into this folder")
    args = parser.parse_args()
    for size in SIZES:
        write(args.out, f"bundled-dct8-{size}.onnx", bundled_encoder(size))
    if args.fixtures:
        for name, data in fixtures().items():
            write(args.fixtures, name, data)
    return 0


if __name__ == "__main__":
    sys.exit(main())
