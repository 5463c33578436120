"""Writes the malformed .npy files of tests/data/malformed/npy/ (run from the repository root).

Each is a valid NumPy 1.0 header followed by too little data; read_npy_f32 must refuse them before it allocates
what the header claims.
"""
import struct


def npy(shape, payload=b""):
    header = "{'descr': '<f4', 'fortran_order': False, 'shape': (%s), }" % "".join(f"{d}, " for d in shape)
    # Pad with spaces to a multiple of 64 bytes including the 10-byte preamble and the newline.
    total = 10 + len(header) + 1
    header += " " * ((64 - total % 64) % 64) + "\n"
    return b"\x93NUMPY\x01\x00" + struct.pack("<H", len(header)) + header.encode("latin1") + payload


files = {
    # 2^40 floats (4 TiB) claimed, none present.
    "shape-2pow40-with-no-data.npy": npy([1 << 40]),
    # 2^31 × 2^31 elements: the product overflows nothing in u64 but is far beyond the file.
    "shape-2pow31-squared-with-8-bytes.npy": npy([1 << 31, 1 << 31], b"\0" * 8),
}
for name, data in files.items():
    with open(f"tests/data/malformed/npy/{name}", "wb") as f:
        f.write(data)
