#!/usr/bin/env python3
"""Writes the seed corpora of tests/fuzz/corpus/<reader>/ (run once; the outputs are committed).

Python's standard library only, plus cjpeg (Debian libjpeg-turbo-progs) for the JPEG seeds. Seeds
are small (a few KiB at most) so that libFuzzer's mutations stay cheap; together they reach each
reader's main paths: every dtype and the misaligned-copy path of safetensors, stored and deflated
(zip64) npz entries with bool masks and ground_height, each image format and JPEG flavour the
decoders take, the sample frame's calibration and the multi-LiDAR layout.
  python3 tests/fuzz/make_seeds.py [SHARED_DIR]
"""
import json, os, struct, subprocess, sys, tempfile, zipfile, zlib

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
SHARED = sys.argv[1] if len(sys.argv) > 1 else os.path.join(ROOT, "..", "shared")
CORPUS = os.path.join(HERE, "corpus")


def put(reader, name, data):
    d = os.path.join(CORPUS, reader)
    os.makedirs(d, exist_ok=True)
    with open(os.path.join(d, name), "wb") as f:
        f.write(data if isinstance(data, bytes) else data.encode())


# --- safetensors -------------------------------------------------------------------------------
def safetensors(tensors, metadata=None, pad=True):
    header, blob = {}, b""
    if metadata:
        header["__metadata__"] = metadata
    for name, dtype, shape, data in tensors:
        header[name] = {"dtype": dtype, "shape": shape, "data_offsets": [len(blob), len(blob) + len(data)]}
        blob += data
    text = json.dumps(header, separators=(",", ":")).encode()
    if pad:
        text += b" " * ((8 - len(text) % 8) % 8)
    return struct.pack("<Q", len(text)) + text + blob


f32 = lambda *v: struct.pack("<%df" % len(v), *v)
put("safetensors", "f32_i64_u8.safetensors", safetensors([("w", "F32", [2, 3], f32(1, 2, 3, 4, 5, 6)),
                                                          ("n", "I64", [1], struct.pack("<q", 7)),
                                                          ("e", "U8", [0], b"")], {"format": "pt"}))
put("safetensors", "half_types.safetensors", safetensors([("a", "F16", [2], struct.pack("<2H", 0x3C00, 0x4000)),
                                                          ("b", "BF16", [2, 1], struct.pack("<2H", 0x3F80, 0x4000)),
                                                          ("c", "F64", [], struct.pack("<d", 0.5)),
                                                          ("d", "I32", [1, 1, 1], struct.pack("<i", -3))]))
put("safetensors", "misaligned_header.safetensors", safetensors([("x", "F32", [3], f32(1, 2, 3))], pad=False))
put("safetensors", "checkpoint_meta.safetensors", safetensors(
    [("model/p", "F32", [2], f32(0.1, 0.2)), ("optim/exp_avg/p", "F32", [2], f32(0, 0))],
    {"format": "vigt-checkpoint/1", "step": "3", "optimizer_steps": "3", "seed": "1", "bad_steps": "0",
     "best_val_loss": "1e300", "data": "synth:seed=1,scenes=8", "model_config": "{}", "train_config": "{}"}))
put("safetensors", "empty_header.safetensors", struct.pack("<Q", 2) + b"{}")

# --- .pcd.bin ------------------------------------------------------------------------------------
pts = lambda rows: b"".join(struct.pack("<5f", *r) for r in rows)
put("lidar", "three_points.pcd.bin", pts([(10, 0, 0, 5, 1), (0, 12, -1, 200, 31), (-20, -5, 0.5, 0, 0)]))
put("lidar", "near_and_ego_box.pcd.bin", pts([(1, 0, 0, 1, 0), (0.5, 0.2, -1.7, 1, 2), (30, 30, 2, 9, 3)]))
put("lidar", "nan_point.pcd.bin", pts([(10, 0, 0, 5, 1), (float("nan"), 0, 0, 0, 0)]))
put("lidar", "bad_ring.pcd.bin", pts([(10, 0, 0, 5, -1), (10, 1, 0, 5, 70000)]))
put("lidar", "not_multiple_of_20.pcd.bin", pts([(10, 0, 0, 5, 1)]) + b"\0")
with open(os.path.join(SHARED, "data", "nuscenes-sample",
                       "n015-2018-07-24-11-22-45+0800__LIDAR_TOP__1532402927647951.pcd.bin"), "rb") as f:
    put("lidar", "sample_first_64_points.pcd.bin", f.read(64 * 20))

# --- calib.json (the fuzz target's folder holds sweep.pcd.bin, front.png and back.jpg, 8x8) -----
with open(os.path.join(SHARED, "data", "nuscenes-sample", "calib.json")) as f:
    sample = json.load(f)
sample["lidar"]["file"] = "sweep.pcd.bin"
sample["lidar"]["num_points"] = 42
for i, (ch, cam) in enumerate(sample["cameras"].items()):
    cam["file"] = "front.png" if i % 2 == 0 else "back.jpg"
    cam["width"] = cam["height"] = 8
sample.pop("conventions", None)
sample.pop("source", None)
put("calib", "sample_six_cameras.json", json.dumps(sample, indent=1))
ident = [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]
cam_fwd = [[0, 0, 1, 1.5], [-1, 0, 0, 0], [0, -1, 0, 1.5], [0, 0, 0, 1]]
K = [[4, 0, 4], [0, 4, 4], [0, 0, 1]]
put("calib", "one_camera.json", json.dumps({"format": "vigt-nuscenes-frame-calib/1",
                                            "lidar": {"file": "sweep.pcd.bin", "T_lidar_to_ego": ident},
                                            "cameras": {"CAM_FRONT": {"file": "front.png", "K": K, "T_cam_to_ego": cam_fwd}}}))
put("calib", "two_lidars_is_front.json", json.dumps({
    "format": "vigt-nuscenes-frame-calib/1", "dataset": "synth", "timestamp_us": 5,
    "lidars": [{"file": "sweep.pcd.bin", "T_lidar_to_ego": ident, "num_points": 42},
               {"file": "sweep.pcd.bin", "T_lidar_to_ego": [[1, 0, 0, 0.5], [0, 1, 0, 0], [0, 0, 1, 2], [0, 0, 0, 1]]}],
    "camera_order": ["side", "ahead"],
    "cameras": {"ahead": {"file": "back.jpg", "K": K, "T_cam_to_ego": cam_fwd, "T_ego_to_cam": [[0, -1, 0, 0], [0, 0, -1, 1.5], [1, 0, 0, -1.5], [0, 0, 0, 1]]},
                "side": {"file": "front.png", "K": K, "T_cam_to_ego": [[1, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 1.5], [0, 0, 0, 1]],
                         "is_front": True, "timestamp_us": 3}}}))

# --- images --------------------------------------------------------------------------------------
def png(w, h, color_type, bit_depth, rows, palette=None):
    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)
    raw = b"".join(b"\0" + r for r in rows)
    out = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, bit_depth, color_type, 0, 0, 0))
    if palette:
        out += chunk(b"PLTE", palette)
    return out + chunk(b"IDAT", zlib.compress(raw)) + chunk(b"IEND", b"")


W = H = 8
put("image", "rgb8.png", png(W, H, 2, 8, [bytes((x * 30 + y * 5 + c * 70) % 256 for x in range(W) for c in range(3)) for y in range(H)]))
put("image", "grey8.png", png(W, H, 0, 8, [bytes((x * 30 + y) % 256 for x in range(W)) for y in range(H)]))
put("image", "rgba8.png", png(W, H, 6, 8, [bytes((x * 9 + c * 60) % 256 for x in range(W) for c in range(4)) for y in range(H)]))
put("image", "palette4.png", png(W, H, 3, 4, [bytes(((x % 4) << 4) | (y % 4) for x in range(W // 2)) for y in range(H)],
                                   palette=bytes(range(12))))
put("image", "rgb16.png", png(4, 4, 2, 16, [bytes((x * 40 + c) % 256 for x in range(4 * 6) for c in range(1)) for y in range(4)]))
with tempfile.TemporaryDirectory() as tmp:
    ppm, pgm = os.path.join(tmp, "a.ppm"), os.path.join(tmp, "a.pgm")
    with open(ppm, "wb") as f:
        f.write(b"P6 16 16 255\n" + bytes((x * 16 + y * 3 + c * 80) % 256 for y in range(16) for x in range(16) for c in range(3)))
    with open(pgm, "wb") as f:
        f.write(b"P5 16 16 255\n" + bytes((x * 16 + y) % 256 for y in range(16) for x in range(16)))
    for name, args, src in [("baseline.jpg", [], ppm), ("progressive.jpg", ["-progressive"], ppm),
                            ("grey.jpg", [], pgm), ("restart_420.jpg", ["-restart", "1", "-sample", "2x2"], ppm),
                            ("arithmetic.jpg", ["-arithmetic"], ppm), ("optimized_444.jpg", ["-optimize", "-sample", "1x1"], ppm)]:
        put("image", name, subprocess.run(["cjpeg", "-quality", "80"] + args + [src], check=True, capture_output=True).stdout)

# --- npz (numpy's layout: zip64 extras forced, as np.savez writes them) ---------------------------
def npy(descr, shape, data):
    shape_s = "(" + ", ".join(str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"
    header = "{'descr': '%s', 'fortran_order': False, 'shape': %s, }" % (descr, shape_s)
    header += " " * ((64 - (10 + len(header) + 1) % 64) % 64) + "\n"
    return b"\x93NUMPY\x01\x00" + struct.pack("<H", len(header)) + header.encode() + data


def npz(arrays, compression):
    import io
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=compression) as z:
        for name, data in arrays:
            with z.open(name + ".npy", "w", force_zip64=True) as f:
                f.write(data)
    return buf.getvalue()


# The target's first byte picks the mode (fuzz_occ3d.cpp): 0 = the .npz itself, 1/2 = .npy payloads
# it zips (stored/deflated) itself.
SEP = b"\n--npy--\n"
S = (2, 3, 2)
n = 12
sem, ml, mc = bytes(i % 18 for i in range(n)), bytes(i % 2 for i in range(n)), bytes((i + 1) % 2 for i in range(n))
put("occ3d", "stored.npz", b"\0" + npz([("semantics", npy("|u1", S, sem)), ("mask_lidar", npy("|u1", S, ml)),
                                ("mask_camera", npy("|u1", S, mc))], zipfile.ZIP_STORED))
put("occ3d", "deflated_bool_masks.npz", b"\0" + npz([("semantics", npy("|u1", S, sem)), ("mask_lidar", npy("|b1", S, ml)),
                                             ("mask_camera", npy("|b1", S, mc))], zipfile.ZIP_DEFLATED))
put("occ3d", "with_ground_height.npz", b"\0" + npz([("semantics", npy("|u1", S, sem)), ("mask_lidar", npy("|u1", S, ml)),
                                            ("mask_camera", npy("|u1", S, mc)),
                                            ("ground_height", npy("<f4", S[:2], struct.pack("<6f", *range(6))))], zipfile.ZIP_STORED))
put("occ3d", "missing_mask.npz", b"\0" + npz([("semantics", npy("|u1", S, sem))], zipfile.ZIP_DEFLATED))
arrays = [npy("|u1", S, sem), npy("|b1", S, ml), npy("|u1", S, mc), npy("<f4", S[:2], struct.pack("<6f", *range(6)))]
put("occ3d", "payloads_stored.bin", b"\1" + SEP.join(arrays))
put("occ3d", "payloads_deflated.bin", b"\2" + SEP.join(arrays[:3]))
put("occ3d", "payloads_v2_header.bin", b"\1" + SEP.join([b"\x93NUMPY\x02\x00" + struct.pack("<I", 70) +
                                                         b"{'descr': '|u1', 'fortran_order': False, 'shape': (2, 3, 2), }".ljust(69) + b"\n" + sem,
                                                         npy("|u1", S, ml), npy("|u1", S, mc)]))

# --- configs -------------------------------------------------------------------------------------
for name in ("micro.json", "tiny.json", "paper.json"):
    with open(os.path.join(ROOT, "configs", name)) as f:
        put("config", name, f.read())
with open(os.path.join(SHARED, "fixtures", "official-micro", "config.json")) as f:
    fixture = json.load(f)  # its model sections (the rest is 28 KB of notes the reader ignores)
put("config", "official_micro_fixture.json", json.dumps({k: fixture[k] for k in ("seed", "vigt_hf_config", "backbone_constructor",
                                                                                  "projector_heads_override")}, indent=1))
put("config", "train_only.json", json.dumps({"train": {"steps": 3, "lr": 1e-3, "positives": 16, "negatives": 16,
                                                       "negatives_from_outside_returns": False, "zero_images": True}}))
