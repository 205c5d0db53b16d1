"""The one path from a KITTI frame to a stored disparity, shared by the cache writer and the live source.

    uint8 RGB (H0, W0, 3) -> float (3, H_in, W_in) in [0, 1], resized bilinear + antialias to the
    network's input size (the resize `DisparityPredictor.predict` does; done here in the DataLoader
    workers, so the device receives small batches and the network does not resize again)
    --predict--> (B, 1, h, w) fraction of width --bilinear to the stored (H, W) if it differs--> float16

A disparity as a fraction of width is unchanged by resizing, so no rescaling is needed. Because the
cache and the live source both go through `prepare_image` and `disparity_batch`, the VO sees the same
values from either.
"""
from __future__ import annotations

from typing import Callable

import numpy as np
import torch
import torch.nn.functional as F

from advo.depth.errors import InputError

Predict = Callable[[torch.Tensor], torch.Tensor]  # (B,3,H,W) float in [0,1] -> (B,1,h,w) fraction of width


def prepare_image(image: np.ndarray, input_size: tuple[int, int], where: str = "image") -> torch.Tensor:
    """uint8 (H0, W0, 3) RGB -> float32 (3, H_in, W_in) in [0, 1] at the network's ``input_size`` (W, H)."""
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise InputError(f"{where}: expected a uint8 (H, W, 3) RGB image, got {image.dtype} {image.shape}")
    x = torch.from_numpy(np.ascontiguousarray(image)).permute(2, 0, 1).float().div_(255.0)
    width, height = input_size
    if x.shape[1:] != (height, width):
        # the same resize as DisparityPredictor.predict: bilinear, antialiased when shrinking
        x = F.interpolate(x[None], size=(height, width), mode="bilinear", align_corners=False, antialias=True)[0]
    return x.contiguous()


class FrameDataset(torch.utils.data.Dataset):
    """Frames of one camera of a `advo.pipeline.data.kitti.Sequence`, resized for the network.

    Item: ``(index, float32 (3, H_in, W_in) tensor)``, or ``(index, str)`` with a one-line error when the
    frame cannot be read (so the message reaches the CLI as one line, not as a worker traceback).
    """

    def __init__(self, seq, cam: int, input_size: tuple[int, int]):
        self.seq, self.cam, self.input_size = seq, cam, tuple(input_size)

    def __len__(self) -> int:
        return len(self.seq)

    def __getitem__(self, index: int):
        try:
            image = self.seq.image(index, self.cam)
            return index, prepare_image(image, self.input_size, str(self.seq.image_path(index, self.cam)))
        except InputError as exc:
            return index, str(exc)
        except Exception as exc:  # cv2/PIL raise assorted types on a corrupt file
            return index, f"{self.seq.image_path(index, self.cam)}: cannot read frame ({type(exc).__name__}: {exc})"


def collate_frames(items) -> tuple[list[int], torch.Tensor]:
    """Stack a chunk's frames into float32 (B, 3, H_in, W_in); a frame that failed becomes InputError."""
    for _, image in items:
        if isinstance(image, str):
            raise InputError(image)
    return [i for i, _ in items], torch.stack([image for _, image in items])


def disparity_batch(predict: Predict, images: torch.Tensor, out_size: tuple[int, int], device: torch.device,
                    half: bool = True) -> torch.Tensor:
    """float (B, 3, H_in, W_in) in [0, 1] -> float16 (B, H, W) disparity (fraction of width) on the CPU.

    ``out_size`` is the stored (W, H); ``half=False`` returns float32 (not rounded to the cache's
    float16). The predictor owns its precision and memory format (`DisparityPredictor`). Call under
    ``torch.inference_mode()``.
    """
    if images.ndim != 4 or images.shape[1] != 3 or not images.is_floating_point():
        raise ValueError(f"images: expected float (B, 3, H, W), got {images.dtype} {tuple(images.shape)}")
    disp = predict(images.to(device, non_blocking=True))
    if disp.ndim != 4 or disp.shape[:2] != (images.shape[0], 1):
        raise ValueError(f"predictor returned {tuple(disp.shape)}, expected (B={images.shape[0]}, 1, h, w)")
    disp = disp.float()
    width, height = out_size
    if disp.shape[2:] != (height, width):
        disp = F.interpolate(disp, size=(height, width), mode="bilinear", align_corners=False)
    return disp[:, 0].to(torch.float16 if half else torch.float32).cpu().contiguous()
