"""Depth wire format: round trip, and every kind of malformed frame refused, counted, never raised."""

from __future__ import annotations

import struct

import numpy as np

from drivers.camera.wire import HEADER_SIZE, DepthFrame, FrameDecoder, decode_frame, encode_frame


def _frame(w: int = 8, h: int = 6) -> DepthFrame:
    counts = np.arange(w * h, dtype=np.uint16).reshape(h, w) * 37
    return DepthFrame("cam0", 41, 1_700_000_000.25, 0.001, counts)


def test_round_trip_keeps_every_field() -> None:
    f = _frame()
    g, reason = decode_frame(encode_frame(f))
    assert reason == "" and g is not None
    assert (g.camera, g.seq, g.stamp, g.width, g.height) == ("cam0", 41, f.stamp, 8, 6)
    assert abs(g.depth_unit_m - 0.001) < 1e-9
    assert np.array_equal(g.counts, f.counts)
    assert np.allclose(g.metres(), f.counts * 0.001, atol=1e-6)


def _patch(buf: bytes, offset: int, fmt: str, value: object) -> bytes:
    b = bytearray(buf)
    struct.pack_into(fmt, b, offset, value)
    return bytes(b)


def test_malformed_frames_are_refused_and_counted_by_reason() -> None:
    good = encode_frame(_frame())
    cases = {
        "truncated": [good[:5], good[: HEADER_SIZE - 1], good[:-2]],
        "magic": [b"XXXX" + good[4:]],
        "version": [_patch(good, 4, "<H", 9)],
        "non_finite": [_patch(good, 32, "<d", float("nan")), _patch(good, 44, "<f", float("inf")),
                       _patch(good, 44, "<f", -1.0)],
        "bad_dims": [_patch(good, 40, "<H", 0), _patch(good, 42, "<H", 5000)],
        "wrong_size": [good + b"\0\0"],
        "crc": [good[:-1] + bytes([good[-1] ^ 1])],
    }
    dec = FrameDecoder()
    for reason, bufs in cases.items():
        for b in bufs:
            assert decode_frame(b) == (None, reason), reason
            assert dec.decode(b) is None
    assert dec.accepted == 0
    assert dict(dec.rejected) == {k: len(v) for k, v in cases.items()}
    assert dec.decode(good) is not None and dec.accepted == 1


def test_decoder_refuses_other_image_sizes_and_survives_garbage() -> None:
    dec = FrameDecoder(expect_size=(8, 6))
    assert dec.decode(encode_frame(_frame(4, 4))) is None
    assert dec.rejected["bad_dims"] == 1
    rng = np.random.default_rng(0)
    for n in (0, 1, 7, 52, 53, 200):
        assert dec.decode(rng.integers(0, 256, n, dtype=np.uint8).tobytes()) is None
