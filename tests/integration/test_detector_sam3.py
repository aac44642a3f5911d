"""SAM3 backend: a tiny randomly initialised Sam3Model saved to disk runs request -> model -> masks -> reply on CPU."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest

from companion.cli import CliError
from companion.perception.protocol import DetectRequest, decode_reply, encode_request
from sitl.detector.server import DetectorServer

torch = pytest.importorskip("torch")
transformers = pytest.importorskip("transformers")

from sitl.detector.sam3 import Sam3Backend, Sam3Error, check_checkpoint  # noqa: E402

HS = 32  # hidden size of every tiny sub-model


def _tiny_config() -> object:
    """A SAM3 config small enough to run in milliseconds: 112 px input, 2 ViT layers, 8 queries."""
    return transformers.Sam3Config(
        vision_config={
            "backbone_config": {
                "model_type": "sam3_vit_model",
                "hidden_size": HS,
                "intermediate_size": 64,
                "num_hidden_layers": 2,
                "num_attention_heads": 2,
                "image_size": 112,
                "patch_size": 14,
                "window_size": 4,
                "global_attn_indexes": [1],
                "pretrain_image_size": 112,
            },
            "fpn_hidden_size": HS,
            "backbone_feature_sizes": [[32, 32], [16, 16], [8, 8]],
        },
        text_config={
            "model_type": "clip_text_model",
            "vocab_size": 64,
            "hidden_size": HS,
            "intermediate_size": 64,
            "projection_dim": HS,
            "num_hidden_layers": 1,
            "num_attention_heads": 2,
            "max_position_embeddings": 32,
            "bos_token_id": 0,
            "eos_token_id": 1,
            "pad_token_id": 1,
        },
        geometry_encoder_config={
            "hidden_size": HS,
            "num_layers": 1,
            "num_attention_heads": 2,
            "intermediate_size": 64,
        },
        detr_encoder_config={
            "hidden_size": HS,
            "num_layers": 1,
            "num_attention_heads": 2,
            "intermediate_size": 64,
        },
        detr_decoder_config={
            "hidden_size": HS,
            "num_layers": 1,
            "num_queries": 8,
            "num_attention_heads": 2,
            "intermediate_size": 64,
        },
        mask_decoder_config={"hidden_size": HS, "num_attention_heads": 2},
    )


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """save_pretrained of a random tiny Sam3Model plus a tiny CLIP tokenizer (letters as tokens)."""
    out = tmp_path_factory.mktemp("sam3-tiny")
    torch.manual_seed(0)
    transformers.Sam3Model(_tiny_config()).eval().save_pretrained(out)
    vocab = {"<|startoftext|>": 0, "<|endoftext|>": 1}
    for ch in "abcdefghijklmnopqrstuvwxyz":
        vocab.setdefault(ch, len(vocab))
        vocab.setdefault(ch + "</w>", len(vocab))
    (out / "vocab.json").write_text(json.dumps(vocab))
    (out / "merges.txt").write_text("#version: 0.2\n")
    tok = transformers.CLIPTokenizerFast(
        vocab_file=str(out / "vocab.json"), merges_file=str(out / "merges.txt")
    )
    tok.save_pretrained(out)
    (out / "preprocessor_config.json").write_text(
        json.dumps({"size": {"height": 112, "width": 112}, "image_mean": [0.5] * 3, "image_std": [0.5] * 3})
    )
    return out


def test_request_model_masks_reply(tiny_checkpoint: Path) -> None:
    """A wire request through DetectorServer.handle with the SAM3 backend gives a reply with frame-sized masks."""
    backend = Sam3Backend.from_pretrained(tiny_checkpoint, device="cpu", score_threshold=0.0)
    assert backend.device == "cpu" and backend.input_hw == (112, 112)
    server = DetectorServer(backend, "inproc://unused")
    rgb = np.random.default_rng(0).integers(0, 256, (90, 160, 3), dtype=np.uint8)
    reply = decode_reply(server.handle(encode_request(DetectRequest("chair", 3, rgb, req_id=5), "jpeg")))
    server.close()
    assert reply.error is None and reply.req_id == 5 and reply.frame_id == 3
    assert reply.detections, "random tiny model with threshold 0 should report some masks"
    scores = [d.score for d in reply.detections]
    assert scores == sorted(scores, reverse=True) and all(0.0 <= s <= 1.0 for s in scores)
    for d in reply.detections:
        assert d.mask.shape == (90, 160) and d.mask.any() and d.label == "chair"
        x0, y0, x1, y1 = d.box_xyxy
        assert 0 <= x0 <= x1 <= 160 and 0 <= y0 <= y1 <= 90


def test_text_embedding_is_reused_and_threshold_applies(tiny_checkpoint: Path) -> None:
    """The same prompt reuses its text embedding; a threshold of 1 reports nothing."""
    backend = Sam3Backend.from_pretrained(tiny_checkpoint, device="cpu", score_threshold=1.0)
    rgb = np.zeros((40, 60, 3), dtype=np.uint8)
    assert backend.detect("tv", rgb) == []
    cached = backend._text_cache
    backend.detect("tv", rgb)
    assert backend._text_cache is cached


def test_missing_or_incomplete_weights_are_one_line(tmp_path: Path, tiny_checkpoint: Path) -> None:
    """No directory, a directory without weights or with another model type: Sam3Error, one line."""
    with pytest.raises(Sam3Error, match="does not exist"):
        check_checkpoint(tmp_path / "nope")
    partial = tmp_path / "partial"
    partial.mkdir()
    (partial / "config.json").write_text(json.dumps({"model_type": "sam3"}))
    with pytest.raises(Sam3Error, match="incomplete: missing model.safetensors") as info:
        Sam3Backend.from_pretrained(partial)
    assert "\n" not in str(info.value)
    other = tmp_path / "other"
    other.mkdir()
    for f in tiny_checkpoint.iterdir():
        (other / f.name).write_bytes(f.read_bytes())
    (other / "config.json").write_text(json.dumps({"model_type": "bert"}))
    with pytest.raises(Sam3Error, match="expected 'sam3'"):
        check_checkpoint(other)


def test_cli_reports_missing_weights(tmp_path: Path) -> None:
    """``goalswarm detector --backend sam3`` without or with a bad --weights is a CliError."""
    from sitl.detector import cli as detector_cli

    parser = detector_cli.build_parser("goalswarm detector")
    with pytest.raises(CliError, match="needs --weights"):
        detector_cli.run(parser.parse_args(["--backend", "sam3"]))
    args: argparse.Namespace = parser.parse_args(["--backend", "sam3", "--weights", str(tmp_path / "x")])
    with pytest.raises(CliError, match="does not exist"):
        detector_cli.run(args)


def test_corrupt_safetensors_is_one_line(
    tmp_path: Path, tiny_checkpoint: Path, capsys: pytest.CaptureFixture
) -> None:
    """A checkpoint whose model.safetensors is garbage: `goalswarm detector --backend sam3` exits 2 with
    one line naming the directory and the safetensors error (no SafetensorError traceback)."""
    from companion.cli import main

    bad = tmp_path / "corrupt"
    bad.mkdir()
    for f in tiny_checkpoint.iterdir():
        (bad / f.name).write_bytes(f.read_bytes())
    (bad / "model.safetensors").write_bytes(b"\x00\x01not a safetensors file" * 10)
    with pytest.raises(Sam3Error, match="cannot load SAM3 from") as info:
        Sam3Backend.from_pretrained(bad, device="cpu")
    assert "\n" not in str(info.value)
    capsys.readouterr()
    assert main(["detector", "--backend", "sam3", "--weights", str(bad), "--device", "cpu"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("goalswarm detector: cannot load SAM3 from"), err
