import msgpack
import numpy as np
import pytest

from isp.serve import protocol
from isp.serve.protocol import ProtocolError


@pytest.mark.parametrize("dtype", [np.uint8, np.float32, np.float64, np.int64, ">f8"])
def test_array_round_trip(dtype):
    array = (np.arange(24).reshape(2, 3, 4) * 3).astype(dtype)
    back = protocol.decode_array(protocol.unpack(protocol.pack({"type": "x", "a": array}))["a"], "a")
    np.testing.assert_array_equal(back, array)
    assert back.dtype.byteorder in ("<", "|", "=")


def _encoded(**changes):
    obj = protocol.encode_array(np.zeros((2, 3), np.float32))
    obj.update(changes)
    return obj


@pytest.mark.parametrize(
    "obj, match",
    [
        (_encoded(dtype="|O"), "dtype '\\|O' is not allowed"),
        (_encoded(dtype="<U4"), "not allowed"),
        (_encoded(shape=[2, 4]), "24 bytes do not match shape \\(2, 4\\)"),
        (_encoded(shape=[-1, 6]), "non-negative integers"),
        (_encoded(shape=[2**62, 4], data=b""), "do not match shape"),  # int64 arithmetic would wrap to 0 bytes
        (_encoded(shape="2x3"), "list of at most"),
        (_encoded(data="text"), "raw bytes"),
        ([1, 2, 3], "expected an encoded array"),
    ],
)
def test_decode_array_rejects(obj, match):
    with pytest.raises(ProtocolError, match=match):
        protocol.decode_array(obj, "obs.eef_pos")


def test_unpack_rejects_garbage_and_text():
    with pytest.raises(ProtocolError, match="not valid msgpack"):
        protocol.unpack(b"\xc1\xff\x00garbage")
    with pytest.raises(ProtocolError, match="text frame"):
        protocol.unpack("{}")
    with pytest.raises(ProtocolError, match="string 'type'"):
        protocol.unpack(msgpack.packb([1, 2]))


def test_decode_frame_needs_exact_keys():
    keys = ("image", "eef_pos")
    good = {
        "image": protocol.encode_array(np.zeros((4, 4, 3), np.uint8)),
        "eef_pos": protocol.encode_array(np.zeros(3)),
    }
    assert set(protocol.decode_frame(good, keys)) == set(keys)
    with pytest.raises(ProtocolError, match="missing \\['eef_pos'\\]"):
        protocol.decode_frame({"image": good["image"]}, keys)
    with pytest.raises(ProtocolError, match="unexpected \\['extra'\\]"):
        protocol.decode_frame({**good, "extra": good["eef_pos"]}, keys)


def test_pack_never_pickles():
    with pytest.raises(TypeError, match="cannot encode"):
        protocol.pack({"type": "x", "obj": object()})
