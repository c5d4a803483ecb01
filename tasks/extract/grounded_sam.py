"""`grounded-sam` segmenter: open-vocabulary boxes from transformers Grounding DINO prompted with the clip's object
name, then SAM prompted with the best box gives the start-frame mask. Both load from local folders only.

The original (egoscaler-original.md) keeps boxes scoring >= 0.3 and, among several SAM masks, the one overlapping a
hand-object detector's object box best. Without that detector the box with the highest score wins, and among SAM's
multimask outputs the one with the highest predicted IoU."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tasks.errors import BackendError, EmptyMaskError
from tasks.extract.clip import ClipInput


@dataclass(frozen=True)
class GroundedSamParams:
    detector_weights: str = ""  # local folder: GroundingDinoForObjectDetection + GroundingDinoProcessor files
    sam_weights: str = ""  # local folder: SamModel + SamProcessor files
    box_threshold: float = 0.3  # the original's Grounding DINO threshold
    text_threshold: float = 0.25
    mask_threshold: float = 0.0  # on SAM's mask logits
    device: str = "cpu"


def grounding_prompt(object_name: str) -> str:
    """Grounding DINO's text convention: lower case, each phrase ending with a period."""
    name = " ".join(object_name.replace("_", " ").split()).lower().strip(" .")
    return f"{name}."


class GroundedSamSegmenter:
    name = "grounded-sam"

    def __init__(self, params: GroundedSamParams):
        import torch
        from transformers import AutoProcessor, GroundingDinoForObjectDetection, SamModel, SamProcessor

        for field_name in ("detector_weights", "sam_weights"):
            if not getattr(params, field_name):
                raise BackendError(f"segmenter 'grounded-sam' needs grounded_sam.{field_name}, a local model folder")
        try:
            self.detector_processor = AutoProcessor.from_pretrained(params.detector_weights, local_files_only=True)
            self.detector = GroundingDinoForObjectDetection.from_pretrained(params.detector_weights,
                                                                            local_files_only=True)
        except (OSError, ValueError) as exc:
            raise BackendError(f"grounded-sam: cannot load Grounding DINO from {params.detector_weights}: {exc}"
                               ) from exc
        try:
            self.sam_processor = SamProcessor.from_pretrained(params.sam_weights, local_files_only=True)
            self.sam = SamModel.from_pretrained(params.sam_weights, local_files_only=True)
        except (OSError, ValueError) as exc:
            raise BackendError(f"grounded-sam: cannot load SAM from {params.sam_weights}: {exc}") from exc
        self.detector.to(params.device).eval()
        self.sam.to(params.device).eval()
        self.params, self.torch = params, torch

    def detect(self, image: np.ndarray, object_name: str) -> tuple[np.ndarray, np.ndarray]:
        """(boxes (K, 4) x0 y0 x1 y1 pixels, scores (K,)) above the box threshold, best first."""
        torch, p = self.torch, self.params
        inputs = self.detector_processor(images=image, text=grounding_prompt(object_name), return_tensors="pt")
        inputs = inputs.to(p.device)
        with torch.no_grad():
            outputs = self.detector(**inputs)
        result = self.detector_processor.post_process_grounded_object_detection(
            outputs, inputs["input_ids"], threshold=p.box_threshold, text_threshold=p.text_threshold,
            target_sizes=[image.shape[:2]])[0]
        scores = result["scores"].cpu().numpy()
        boxes = result["boxes"].cpu().numpy().reshape(-1, 4)
        order = np.argsort(-scores, kind="stable")
        return boxes[order], scores[order]

    def mask_from_box(self, image: np.ndarray, box: np.ndarray) -> np.ndarray:
        """(H, W) bool: SAM's highest-IoU mask for one box prompt."""
        torch, p = self.torch, self.params
        inputs = self.sam_processor(images=image, input_boxes=[[[float(v) for v in box]]], return_tensors="pt")
        inputs = inputs.to(p.device)
        with torch.no_grad():
            outputs = self.sam(**inputs, multimask_output=True)
        masks = self.sam_processor.image_processor.post_process_masks(
            outputs.pred_masks.cpu(), inputs["original_sizes"].cpu(), inputs["reshaped_input_sizes"].cpu(),
            mask_threshold=p.mask_threshold, binarize=True)[0]  # (boxes, masks, H, W)
        best = int(outputs.iou_scores[0, 0].argmax())
        return masks[0, best].numpy().astype(bool)

    def segment(self, clip: ClipInput, depth: np.ndarray) -> np.ndarray:
        if not clip.object_name:
            raise EmptyMaskError(f"clip {clip.clip_id}: segmenter 'grounded-sam' needs an object name")
        image = clip.frames[0]
        boxes, scores = self.detect(image, clip.object_name)
        if len(boxes) == 0:
            raise EmptyMaskError(f"clip {clip.clip_id}: Grounding DINO found no '{clip.object_name}' box scoring "
                                 f">= {self.params.box_threshold} on the start frame")
        height, width = image.shape[:2]
        box = np.clip(boxes[0], 0, [width - 1, height - 1, width - 1, height - 1])
        return self.mask_from_box(image, box)
