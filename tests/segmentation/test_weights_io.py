"""Weights files: safetensors round trip, fp16, and refusal of wrong / tampered / truncated files."""

import json
import struct

import pytest
import torch
from safetensors.torch import save_file

from app.errors import WeightsError
from app.segmentation.model import SemiResNeXtUnet, build_model
from app.segmentation.weights import load_model, load_models, read_weights, save_weights


@pytest.fixture(scope="module")
def model() -> SemiResNeXtUnet:
    torch.manual_seed(1)
    m = build_model()
    # Non-trivial BN statistics so the round trip checks buffers too.
    m.train()
    with torch.no_grad():
        m(torch.rand(4, 1, 64, 64))
    return m.eval()


def _out(m, x):
    with torch.no_grad():
        return m(x)


def test_round_trip_fp32_is_exact(model, tmp_path):
    path = save_weights(tmp_path / "w.safetensors", model, info={"note": "test"})
    loaded = load_model(path)
    x = torch.rand(2, 1, 64, 64)
    assert torch.equal(_out(model, x), _out(loaded, x))
    _, info = read_weights(path)
    assert info.roles == ("model",) and info.dtype == "float32" and info.info == {"note": "test"}


def test_round_trip_fp16_is_close_and_smaller(model, tmp_path):
    p32 = save_weights(tmp_path / "a.safetensors", model)
    p16 = save_weights(tmp_path / "b.safetensors", model, fp16=True)
    assert p16.stat().st_size < 0.6 * p32.stat().st_size
    x = torch.rand(2, 1, 64, 64)
    diff = (_out(model, x) - _out(load_model(p16), x)).abs().max().item()
    assert diff < 0.05, f"fp16 max diff {diff}"


def test_two_roles(model, tmp_path):
    other = build_model().eval()
    path = save_weights(tmp_path / "mt.safetensors", {"teacher": model, "student": other}, primary="student")
    models = load_models(path)
    assert set(models) == {"teacher", "student"}
    x = torch.rand(1, 1, 64, 64)
    assert torch.equal(_out(load_model(path), x), _out(other, x))
    assert torch.equal(_out(load_model(path, role="teacher"), x), _out(model, x))
    with pytest.raises(WeightsError, match="no role"):
        load_model(path, role="nobody")


def test_wrong_architecture_is_refused(tmp_path):
    # A plain safetensors file of another network.
    path = tmp_path / "other.safetensors"
    save_file({"model/conv.weight": torch.zeros(3, 3)}, str(path), metadata={"format": "venibot-weights",
              "architecture": "unet", "architecture_version": "1"})  # fmt: skip
    with pytest.raises(WeightsError, match="architecture"):
        load_model(path)
    with pytest.raises(WeightsError, match="layout"):
        save_weights(tmp_path / "x.safetensors", torch.nn.Conv2d(1, 2, 3))


def test_tampered_tensor_is_refused(model, tmp_path):
    path = save_weights(tmp_path / "w.safetensors", model)
    raw = bytearray(path.read_bytes())
    raw[-10] ^= 0xFF  # flip bits in the last tensor's bytes
    path.write_bytes(bytes(raw))
    with pytest.raises(WeightsError, match="tampered"):
        load_model(path)


def test_tampered_header_is_refused(model, tmp_path):
    path = save_weights(tmp_path / "w.safetensors", model)
    raw = path.read_bytes()
    (n,) = struct.unpack("<Q", raw[:8])
    header = json.loads(raw[8 : 8 + n])
    # Forge the provenance (e.g. claim better metrics) and re-pack the header.
    header["__metadata__"]["info"] = json.dumps({"metrics": "forged"})
    new = json.dumps(header).encode()
    path.write_bytes(struct.pack("<Q", len(new)) + new + raw[8 + n :])
    with pytest.raises(WeightsError):
        load_model(path)


def test_truncated_file_is_refused(model, tmp_path):
    path = save_weights(tmp_path / "w.safetensors", model)
    raw = path.read_bytes()
    path.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(WeightsError, match="truncated"):
        load_model(path)


def test_not_safetensors_and_missing(tmp_path):
    import pickle

    zipped = tmp_path / "w.pt"
    torch.save({"a": torch.zeros(1)}, zipped)
    bare = tmp_path / "w.pkl"
    bare.write_bytes(pickle.dumps({"a": 1}, protocol=4))
    for path in (zipped, bare):  # named as a pickle, never unpickled
        with pytest.raises(WeightsError, match="PyTorch pickle.*never loaded.*final.safetensors"):
            load_model(path)
    noise = tmp_path / "w.bin"
    noise.write_bytes(b"\x00\x01" * 50)
    with pytest.raises(WeightsError, match="not a readable safetensors file"):
        load_model(noise)
    with pytest.raises(WeightsError, match="not found"):
        load_model(tmp_path / "missing.safetensors")
