#!/usr/bin/env python3
"""Write an int8 copy of an ONNX encoder, statically quantised with ONNX Runtime's own tools and
calibrated on nominal frames of a recorded data set (issue 25: a cheaper encoder pass).

    scripts/quantize_encoder.py --encoder models/mobilenetv2-s8-128.onnx --dataset out/pusht \\
        --out models/mobilenetv2-s8-128-int8.onnx

What it does:
  * reads the camera frames of the data set's nominal episodes of the `train` split (the split
    the world model trained on; never a calibration or evaluation episode), every `--stride`-th
    frame of each, up to `--frames` frames, decoded from the episodes' MCAP files
    (foxglove.CompressedImage, PNG) and converted as wmwatch's tokenizer converts them:
    RGB planes, `v / 127.5 - 1`;
  * `onnxruntime.quantization.quant_pre_process` (ONNX shape inference and graph fusion), then
    `quantize_static` in the QDQ format: weights int8 per output channel, activations uint8
    per tensor, ranges by the MinMax calibration over those frames;
  * checks the result: the latent shape is the float encoder's, and prints the relative error
    of its latents against the float encoder's on held-out nominal frames (the `val` split).

The int8 encoder is a different encoder: a model card names the encoder's content hash, so a
world model trained on the float encoder's latents refuses its latents, and a model for it is
trained on its latents (README, "Load": "The int8 encoder and a step-local first block"). The
shipped copies were written by

    scripts/quantize_encoder.py --encoder models/mobilenetv2-s8-128.onnx --dataset out/pusht \\
        --out models/mobilenetv2-s8-128-int8.onnx
    scripts/quantize_encoder.py --encoder models/mobilenetv2-s8-96.onnx --dataset out/pusht96 \\
        --out models/mobilenetv2-s8-96-int8.onnx

with out/pusht data set 1 (`wmwatch sim record --out out/pusht --seed 1 --size 128 --nominal
240` and its four faults, README "The Push-T experiment") and out/pusht96 the same command at
`--size 96`; two runs gave byte-identical files (ONNX Runtime 1.31.1).

No PIL is needed: the PNG decoder below handles what the simulator writes (8-bit RGB or RGBA,
no interlace, the five row filters).
"""

import argparse
import base64
import json
import os
import struct
import sys
import tempfile
import zlib

import numpy as np

ROOT = os.path.normpath(os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))


def png_rgb(data):
    """An 8-bit RGB(A) PNG's pixels as `[H, W, 3]` uint8."""
    if data[:8] != b"\x89PNG\r\n\x1a\n":
        raise ValueError("not a PNG")
    pos, idat, header = 8, [], None
    while pos < len(data):
        (length,) = struct.unpack(">I", data[pos:pos + 4])
        kind = data[pos + 4:pos + 8]
        body = data[pos + 8:pos + 8 + length]
        pos += 12 + length
        if kind == b"IHDR":
            header = struct.unpack(">IIBBBBB", body)
        elif kind == b"IDAT":
            idat.append(body)
        elif kind == b"IEND":
            break
    if header is None:
        raise ValueError("PNG without IHDR")
    width, height, depth, color, _, _, interlace = header
    channels = {2: 3, 6: 4}.get(color)
    if depth != 8 or channels is None or interlace != 0:
        raise ValueError(f"PNG depth {depth} colour type {color} interlace {interlace}: only 8-bit RGB/RGBA")
    raw = np.frombuffer(zlib.decompress(b"".join(idat)), dtype=np.uint8)
    stride = width * channels
    rows = raw.reshape(height, stride + 1)
    out = np.zeros((height, stride), dtype=np.int32)
    prev = np.zeros(stride, dtype=np.int32)
    for y in range(height):
        kind, line = rows[y, 0], rows[y, 1:].astype(np.int32)
        if kind == 0:
            cur = line
        elif kind == 2:
            cur = (line + prev) & 0xFF
        else:
            cur = np.zeros(stride, dtype=np.int32)
            for x in range(stride):
                left = cur[x - channels] if x >= channels else 0
                up = prev[x]
                if kind == 1:
                    pred = left
                elif kind == 3:
                    pred = (left + up) >> 1
                elif kind == 4:
                    ul = prev[x - channels] if x >= channels else 0
                    p = left + up - ul
                    pa, pb, pc = abs(p - left), abs(p - up), abs(p - ul)
                    pred = left if pa <= pb and pa <= pc else (up if pb <= pc else ul)
                else:
                    raise ValueError(f"PNG row filter {kind}")
                cur[x] = (line[x] + pred) & 0xFF
        out[y] = cur
        prev = cur
    return out.reshape(height, width, channels)[:, :, :3].astype(np.uint8)


def episode_frames(path, stride, size):
    """Every `stride`-th camera frame of an episode's MCAP file, as `[3, S, S]` float32."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        reader = make_reader(f)
        k = 0
        for _, channel, message in reader.iter_messages():
            if not channel.topic.startswith("/camera"):
                continue
            if k % stride == 0:
                image = json.loads(message.data)
                rgb = png_rgb(base64.b64decode(image["data"]))
                if rgb.shape[:2] != (size, size):
                    raise ValueError(f"{path}: a {rgb.shape[1]}x{rgb.shape[0]} frame, the encoder takes {size}x{size}")
                yield (rgb.astype(np.float32) / 127.5 - 1.0).transpose(2, 0, 1)
            k += 1


def frames_of(dataset, split, stride, limit, size):
    with open(os.path.join(dataset, "manifest.json")) as f:
        manifest = json.load(f)
    episodes = [e for e in manifest["episodes"] if e.get("split") == split and e.get("label") == "nominal"]
    if not episodes:
        raise SystemExit(f"{dataset}/manifest.json: no nominal episode in the {split} split")
    frames = []
    for e in episodes:
        for frame in episode_frames(os.path.join(dataset, e["file"]), stride, size):
            frames.append(frame)
            if len(frames) >= limit:
                return frames, e["id"]
    return frames, episodes[-1]["id"]


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--encoder", default=os.path.join(ROOT, "models", "mobilenetv2-s8-128.onnx"))
    parser.add_argument("--dataset", required=True, help="a recorded data set (wmwatch sim record) with a train split")
    parser.add_argument("--out", required=True, help="the int8 model to write")
    parser.add_argument("--frames", type=int, default=512, help="calibration frames (default 512)")
    parser.add_argument("--stride", type=int, default=10, help="every n-th frame of an episode (default 10)")
    args = parser.parse_args()

    import onnx
    import onnxruntime as ort
    from onnxruntime.quantization import CalibrationDataReader, QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process

    model = onnx.load(args.encoder)
    dims = model.graph.input[0].type.tensor_type.shape.dim
    size = dims[2].dim_value
    input_name = model.graph.input[0].name
    calibration, last = frames_of(args.dataset, "train", args.stride, args.frames, size)
    print(f"calibration: {len(calibration)} frames of {args.dataset}'s nominal train episodes (to {last}), every {args.stride}th")

    class Frames(CalibrationDataReader):
        def __init__(self):
            self.frames = iter(calibration)

        def get_next(self):
            frame = next(self.frames, None)
            return None if frame is None else {input_name: frame[None]}

    with tempfile.TemporaryDirectory() as tmp:
        pre = os.path.join(tmp, "pre.onnx")
        quant_pre_process(args.encoder, pre, skip_symbolic_shape=True)
        quantize_static(pre, args.out, Frames(), quant_format=QuantFormat.QDQ, per_channel=True,
                        activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8)
    print(f"wrote {args.out} ({os.path.getsize(args.out)} bytes)")

    held_out, _ = frames_of(args.dataset, "val", args.stride, 128, size)
    x = np.stack(held_out)
    options = ort.SessionOptions()
    options.intra_op_num_threads = 1
    ref = ort.InferenceSession(args.encoder, options, providers=["CPUExecutionProvider"]).run(None, {input_name: x})[0]
    got = ort.InferenceSession(args.out, options, providers=["CPUExecutionProvider"]).run(None, {input_name: x})[0]
    if got.shape != ref.shape:
        raise SystemExit(f"{args.out}: latents {got.shape}, the float encoder gives {ref.shape}")
    rel = np.linalg.norm(got - ref) / np.linalg.norm(ref)
    print(f"held out: {len(held_out)} frames of the val split: latent relative error (Frobenius) {rel:.4f}, "
          f"largest absolute {np.abs(got - ref).max():.4f} (float latents' std {ref.std():.4f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
