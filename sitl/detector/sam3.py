"""SAM3 detector backend: transformers' ``Sam3Model`` from a local checkpoint directory (no hub).

The checkpoint directory holds what ``save_pretrained`` writes: ``config.json`` (model_type
``sam3``), the weights (``model.safetensors`` or a sharded index), the CLIP tokenizer
(``tokenizer.json`` or ``vocab.json`` + ``merges.txt``) and optionally ``preprocessor_config.json``.

Pre- and post-processing follow ``Sam3Processor`` / ``Sam3ImageProcessor`` (resize to the model's
square input with bilinear antialiasing, rescale by 1/255, normalise by the processor's mean/std;
text padded to 32 tokens; score = sigmoid(query logit) * sigmoid(presence logit); masks upsampled
bilinearly to the frame and thresholded), written here with torch only because transformers'
image processor for SAM3 needs torchvision, which this environment does not have. The text
embedding of a prompt is computed once and reused while the prompt stays the same.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import numpy as np

from companion.perception.protocol import Detection, DetectRequest

__all__ = ["Sam3Backend", "Sam3Error", "check_checkpoint"]

log = logging.getLogger(__name__)

_WEIGHT_FILES = ("model.safetensors", "model.safetensors.index.json", "pytorch_model.bin")
_TEXT_LEN = 32


class Sam3Error(RuntimeError):
    """The SAM3 checkpoint is missing, incomplete or cannot be loaded; ``str()`` is one line."""


def check_checkpoint(weights_dir: Path) -> dict[str, Any]:
    """Validate a SAM3 checkpoint directory; returns its config.json. Raises Sam3Error (one line)."""
    if not weights_dir.is_dir():
        raise Sam3Error(f"SAM3 weights directory {weights_dir} does not exist")
    missing = []
    if not (weights_dir / "config.json").is_file():
        missing.append("config.json")
    if not any((weights_dir / f).is_file() for f in _WEIGHT_FILES):
        missing.append("model.safetensors")
    has_tok = (weights_dir / "tokenizer.json").is_file() or (
        (weights_dir / "vocab.json").is_file() and (weights_dir / "merges.txt").is_file()
    )
    if not has_tok:
        missing.append("tokenizer.json (or vocab.json + merges.txt)")
    if missing:
        raise Sam3Error(f"SAM3 weights directory {weights_dir} is incomplete: missing {', '.join(missing)}")
    try:
        config = json.loads((weights_dir / "config.json").read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as err:
        raise Sam3Error(f"{weights_dir / 'config.json'}: unreadable: {err}".splitlines()[0]) from None
    if not isinstance(config, dict) or config.get("model_type") != "sam3":
        got = config.get("model_type") if isinstance(config, dict) else None
        raise Sam3Error(f"{weights_dir / 'config.json'}: model_type is {got!r}, expected 'sam3'")
    return config


class Sam3Backend:
    """Zero-shot text-prompted instance segmentation with SAM3.

    ``score_threshold``: detections with a lower score are not reported; ``mask_threshold`` on
    the mask probability; ``max_detections`` keeps the best ones.
    """

    latency_ms = 0.0

    def __init__(
        self,
        model: Any,
        tokenizer: Any,
        device: str,
        input_hw: tuple[int, int],
        image_mean: tuple[float, float, float],
        image_std: tuple[float, float, float],
        rescale_factor: float = 1.0 / 255.0,
        score_threshold: float = 0.1,
        mask_threshold: float = 0.5,
        max_detections: int = 20,
    ) -> None:
        import torch

        self._torch = torch
        self.model = model
        self.tokenizer = tokenizer
        self.device = device
        self.input_hw = input_hw
        self._mean = torch.tensor(image_mean, dtype=torch.float32, device=device).view(1, 3, 1, 1)
        self._std = torch.tensor(image_std, dtype=torch.float32, device=device).view(1, 3, 1, 1)
        self.rescale_factor = float(rescale_factor)
        self.score_threshold = float(score_threshold)
        self.mask_threshold = float(mask_threshold)
        self.max_detections = int(max_detections)
        self._text_cache: tuple[str, Any, Any] | None = None

    @classmethod
    def from_pretrained(
        cls,
        weights_dir: str | Path,
        device: str = "auto",
        score_threshold: float = 0.1,
        mask_threshold: float = 0.5,
    ) -> Sam3Backend:
        """Load model and tokenizer from ``weights_dir`` only (no hub); ``device`` auto/cpu/cuda[:N]."""
        path = Path(weights_dir)
        check_checkpoint(path)
        try:
            import torch
            from transformers import AutoTokenizer, Sam3Model
        except ImportError as err:
            raise Sam3Error(
                f"this transformers has no SAM3 support ({err}); need transformers >= 4.57"
            ) from None
        try:
            from safetensors import SafetensorError
        except ImportError:  # safetensors is a transformers dependency; keep the tuple valid anyway
            SafetensorError = RuntimeError  # noqa: N806
        dev = ("cuda" if torch.cuda.is_available() else "cpu") if device == "auto" else device
        try:
            model = Sam3Model.from_pretrained(str(path), local_files_only=True).to(dev).eval()
            tokenizer = AutoTokenizer.from_pretrained(str(path), local_files_only=True)
        except (OSError, ValueError, KeyError, RuntimeError, SafetensorError) as err:
            lines = str(err).splitlines() or [type(err).__name__]
            raise Sam3Error(f"cannot load SAM3 from {path}: {type(err).__name__}: {lines[0]}") from None
        size = model.config.vision_config.image_size
        hw = (size, size) if isinstance(size, int) else (int(size[0]), int(size[1]))
        mean, std, rescale = (0.5, 0.5, 0.5), (0.5, 0.5, 0.5), 1.0 / 255.0
        pre = path / "preprocessor_config.json"
        if pre.is_file():
            try:
                p = json.loads(pre.read_text(encoding="utf-8"))
                if "size" in p and "height" in p["size"]:
                    hw = (int(p["size"]["height"]), int(p["size"]["width"]))
                mean = tuple(p.get("image_mean", mean))  # type: ignore[assignment]
                std = tuple(p.get("image_std", std))  # type: ignore[assignment]
                rescale = float(p.get("rescale_factor", rescale))
            except (OSError, json.JSONDecodeError, TypeError, KeyError, ValueError) as err:
                raise Sam3Error(f"{pre}: unreadable: {str(err).splitlines()[0]}") from None
        log.info("SAM3 loaded from %s on %s, input %dx%d", path, dev, hw[1], hw[0])
        return cls(model, tokenizer, dev, hw, mean, std, rescale, score_threshold, mask_threshold)

    def _text(self, prompt: str) -> tuple[Any, Any]:
        if self._text_cache is not None and self._text_cache[0] == prompt:
            return self._text_cache[1], self._text_cache[2]
        enc = self.tokenizer(
            [prompt], padding="max_length", max_length=_TEXT_LEN, truncation=True, return_tensors="pt"
        )
        ids = enc["input_ids"].to(self.device)
        mask = enc["attention_mask"].to(self.device)
        embeds = self.model.get_text_features(input_ids=ids, attention_mask=mask, return_dict=True)
        self._text_cache = (prompt, embeds, mask)
        return embeds, mask

    def detect_request(self, req: DetectRequest) -> list[Detection]:
        """Serve a wire request (the image only; camera metadata is not used)."""
        return self.detect(req.prompt, req.rgb)

    def detect(self, prompt: str, rgb: np.ndarray) -> list[Detection]:
        """Instances of ``prompt`` in ``rgb`` uint8 (H, W, 3), best first, masks at the frame size."""
        torch = self._torch
        if rgb.ndim != 3 or rgb.shape[2] != 3:
            raise ValueError(f"rgb must be (H, W, 3), got {rgb.shape}")
        h, w = rgb.shape[:2]
        with torch.inference_mode():
            x = torch.from_numpy(np.ascontiguousarray(rgb)).to(self.device).permute(2, 0, 1)[None].float()
            x = torch.nn.functional.interpolate(
                x, size=self.input_hw, mode="bilinear", align_corners=False, antialias=True
            )
            x = (x * self.rescale_factor - self._mean) / self._std
            text_embeds, text_mask = self._text(prompt)
            out = self.model(pixel_values=x, text_embeds=text_embeds, attention_mask=text_mask)
            scores = out.pred_logits[0].sigmoid()
            if out.presence_logits is not None:
                scores = scores * out.presence_logits[0].sigmoid()
            keep = torch.nonzero(scores > self.score_threshold).flatten()
            keep = keep[torch.argsort(scores[keep], descending=True)][: self.max_detections]
            if keep.numel() == 0:
                return []
            masks = torch.nn.functional.interpolate(
                out.pred_masks[0, keep][None].float(), size=(h, w), mode="bilinear", align_corners=False
            )[0]
            masks = (masks.sigmoid() > self.mask_threshold).cpu().numpy()
            boxes = (out.pred_boxes[0, keep].float() * torch.tensor([w, h, w, h], device=self.device)).cpu()
            sc = scores[keep].float().cpu().numpy()
        dets: list[Detection] = []
        for i in range(len(sc)):
            mask = masks[i]
            if not mask.any():
                continue
            x0, y0, x1, y1 = boxes[i].tolist()
            box = (
                int(np.clip(np.floor(x0), 0, w)),
                int(np.clip(np.floor(y0), 0, h)),
                int(np.clip(np.ceil(x1), 0, w)),
                int(np.clip(np.ceil(y1), 0, h)),
            )
            dets.append(Detection(float(sc[i]), box, mask, prompt))
        return dets
