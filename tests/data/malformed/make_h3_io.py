#!/usr/bin/env python3
"""Writes issue 12's malformed mesh, models_info and detections inputs (helper h3-io) into this folder.

Each file must be rejected by its folder's reader alone. Run from anywhere: python3 make_h3_io.py
"""
import json
import os
import struct

HERE = os.path.dirname(os.path.abspath(__file__))


def write(rel, data):
    path = os.path.join(HERE, rel)
    with open(path, "wb") as f:
        f.write(data if isinstance(data, bytes) else data.encode())


TRI = "v 0 0 0\nv 1 0 0\nv 0 1 0\n"
# Item 14: faces with fewer than 3 vertices, out-of-range texture/normal indices.
write("obj/face_with_one_vertex.obj", TRI + "f 1 2 3\nf 1\n")
write("obj/face_with_two_vertices.obj", TRI + "f 1 2 3\nf 1 2\n")
write("obj/face_texture_normal_index_99.obj", TRI + "f 1/99/99 2/99/99 3/99/99\n")
write("obj/face_normal_index_out_of_range.obj", TRI + "vn 0 0 1\nf 1//1 2//1 3//2\n")
write("obj/face_index_zero.obj", TRI + "f 0 1 2\n")

# Item 15: a key given twice, at the top level and inside an entry.
ENTRY = '{"diameter": 1.5, "min_x": 0, "min_y": 0, "min_z": 0, "size_x": 1, "size_y": 1, "size_z": 1}'
write("models_info/duplicate_object_id.json", '{"1": %s, "1": %s}' % (ENTRY, ENTRY.replace("1.5", "9")))
write("models_info/duplicate_field_in_entry.json", '{"1": {"diameter": 1.5, "diameter": 2, "min_x": 0}}')
write("models_info/missing_diameter.json", '{"1": {"min_x": 0, "min_y": 0, "min_z": 0, "size_x": 1, "size_y": 1, "size_z": 1}}')

# Item 13: boxes with zero or negative width/height; a mask size that would need 2^64 bytes.
def det(bbox, **extra):
    d = {"scene_id": 1, "image_id": 1, "category_id": 1, "score": 0.9, "bbox": bbox, "time": 0.1}
    d.update(extra)
    return d

write("detections/bbox_zero_width.json", json.dumps([det([10, 10, 20, 20]), det([5, 5, 0, 12])]))
write("detections/bbox_negative_height.json", json.dumps([det([5, 5, 12, -3])]))
write(
    "detections/rle_size_4294967295_squared.json",
    json.dumps([det([1, 1, 2, 2], segmentation={"size": [4294967295, 4294967295], "counts": [18446744065119617025]})]),
)

# PLY counts from an untrusted header with a tiny body.
HEAD = "ply\nformat binary_little_endian 1.0\nelement vertex {nv}\nproperty float x\nproperty float y\nproperty float z\n" \
       "element face {nf}\nproperty list {ct} int vertex_indices\nend_header\n"
body = struct.pack("<9f", 0, 0, 0, 1, 0, 0, 0, 1, 0)
write("ply/vertex_count_4294967295.ply", HEAD.format(nv=4294967295, nf=1, ct="uchar").encode() + body)
write(
    "ply/face_list_count_4294967295.ply",
    HEAD.format(nv=3, nf=1, ct="uint").encode() + body + struct.pack("<I", 4294967295) + struct.pack("<3i", 0, 1, 2),
)
write("ply/face_count_4294967295.ply", HEAD.format(nv=3, nf=4294967295, ct="uchar").encode() + body + b"\x03" + struct.pack("<3i", 0, 1, 2))
