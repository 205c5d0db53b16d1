"""A stereo pair with a known answer for the trainer tests: random textures and their copies shifted
left by ``shift`` pixels, as a fronto-parallel plane at disparity ``shift / w`` would give."""
import torch


class ShiftedTextures(torch.utils.data.Dataset):
    def __init__(self, n=4, h=32, w=64, shift=4, seed=7):
        g = torch.Generator().manual_seed(seed)
        self.left = torch.rand(n, 3, h, w, generator=g)
        self.right = torch.cat([self.left[..., shift:], self.left[..., -1:].expand(-1, -1, -1, shift)], -1)

    def __len__(self):
        return len(self.left)

    def __getitem__(self, i):
        return {"left": self.left[i], "right": self.right[i]}
