"""TF-Grasp (Swin-transformer U-Net) in PyTorch, with the authors' `state_dict` keys.

The semantics are those of `shared/reference/README.md`: ReLU MLP, LayerNorm eps 1e-5,
cyclic shift by window//2 on odd blocks (none where the feature map is one window),
PatchMerging gathering (0,0),(1,0),(0,1),(1,1), PatchExpand as a plain reshape of the
expanded token buffer, skip concat [x, skip], and four bias-free 1x1 heads without
activations. `state_dict()` of `TFGrasp` has exactly the reference's keys and buffers,
so `tfgrasp-quantize convert` imports a checkpoint saved with `torch.save` unchanged.

    net = TFGrasp(in_chans=1, embed_dim=48)
    net.load_state_dict(torch.load("weights.pt"), strict=True)
    pos, cos, sin, width = net(depth)          # each (B, 1, 224, 224)
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

IMG = 224
PATCH = 4
WINDOW = 7
DEPTHS = (2, 2, 2, 2)
HEADS = (1, 2, 4, 8)
MLP_RATIO = 4
# Buffer present only in the state_dict of the pixel-shuffle variant (`TFGrasp(shuffle=True)`).
SHUFFLE_KEY = "expand_pixel_shuffle"
# Buffer (value 1) marking the exported state_dict of a network trained on the table-surface
# input (`train.py --input table`); `tfgrasp-quantize` reads the depth normalisation from it.
TABLE_KEY = "input_table_surface"


def window_partition(x: torch.Tensor, ws: int) -> torch.Tensor:
    """(B, H, W, C) -> (B * nW, ws*ws, C), windows in row-major order."""
    b, h, w, c = x.shape
    x = x.view(b, h // ws, ws, w // ws, ws, c).permute(0, 1, 3, 2, 4, 5)
    return x.reshape(-1, ws * ws, c)


def window_reverse(x: torch.Tensor, ws: int, h: int, w: int) -> torch.Tensor:
    """Inverse of `window_partition`: (B * nW, ws*ws, C) -> (B, H, W, C)."""
    c = x.shape[-1]
    b = x.shape[0] // ((h // ws) * (w // ws))
    x = x.view(b, h // ws, w // ws, ws, ws, c).permute(0, 1, 3, 2, 4, 5)
    return x.reshape(b, h, w, c)


def relative_position_index(ws: int) -> torch.Tensor:
    """The Swin relative position index (ws*ws, ws*ws) into a (2ws-1)^2 table."""
    coords = torch.stack(torch.meshgrid(torch.arange(ws), torch.arange(ws), indexing="ij"))
    flat = coords.flatten(1)
    rel = (flat[:, :, None] - flat[:, None, :]).permute(1, 2, 0).contiguous()
    rel[:, :, 0] += ws - 1
    rel[:, :, 1] += ws - 1
    rel[:, :, 0] *= 2 * ws - 1
    return rel.sum(-1)


def shift_mask(h: int, w: int, ws: int, shift: int) -> torch.Tensor:
    """The standard Swin region mask (nW, ws*ws, ws*ws) with 0 / -100 entries."""
    img = torch.zeros(1, h, w, 1)
    cnt = 0
    spans = (slice(0, -ws), slice(-ws, -shift), slice(-shift, None))
    for hs in spans:
        for wsl in spans:
            img[:, hs, wsl, :] = cnt
            cnt += 1
    win = window_partition(img, ws).squeeze(-1)
    mask = win[:, None, :] - win[:, :, None]
    return mask.masked_fill(mask != 0, -100.0).masked_fill(mask == 0, 0.0)


class Mlp(nn.Module):
    def __init__(self, dim: int):
        super().__init__()
        self.fc1 = nn.Linear(dim, dim * MLP_RATIO)
        self.fc2 = nn.Linear(dim * MLP_RATIO, dim)

    def forward(self, x):
        return self.fc2(F.relu(self.fc1(x)))


class WindowAttention(nn.Module):
    def __init__(self, dim: int, heads: int, ws: int):
        super().__init__()
        self.heads = heads
        self.scale = (dim // heads) ** -0.5
        self.relative_position_bias_table = nn.Parameter(torch.zeros((2 * ws - 1) ** 2, heads))
        self.register_buffer("relative_position_index", relative_position_index(ws))
        self.qkv = nn.Linear(dim, dim * 3)
        self.proj = nn.Linear(dim, dim)
        nn.init.trunc_normal_(self.relative_position_bias_table, std=0.02)

    def forward(self, x, mask):
        bw, n, c = x.shape
        qkv = self.qkv(x).reshape(bw, n, 3, self.heads, c // self.heads).permute(2, 0, 3, 1, 4)
        q, k, v = qkv[0] * self.scale, qkv[1], qkv[2]
        attn = q @ k.transpose(-2, -1)
        bias = self.relative_position_bias_table[self.relative_position_index.view(-1)]
        attn = attn + bias.view(n, n, -1).permute(2, 0, 1).unsqueeze(0)
        if mask is not None:
            nw = mask.shape[0]
            attn = attn.view(bw // nw, nw, self.heads, n, n) + mask[None, :, None]
            attn = attn.view(-1, self.heads, n, n)
        attn = attn.softmax(dim=-1)
        return self.proj((attn @ v).transpose(1, 2).reshape(bw, n, c))


class SwinBlock(nn.Module):
    def __init__(self, dim: int, res: int, heads: int, shifted: bool):
        super().__init__()
        self.res = res
        self.ws = min(WINDOW, res)
        self.shift = WINDOW // 2 if shifted and res > WINDOW else 0
        self.norm1 = nn.LayerNorm(dim)
        self.attn = WindowAttention(dim, heads, self.ws)
        self.norm2 = nn.LayerNorm(dim)
        self.mlp = Mlp(dim)
        if self.shift:
            self.register_buffer("attn_mask", shift_mask(res, res, self.ws, self.shift))
        else:
            self.attn_mask = None

    def forward(self, x):
        b, l, c = x.shape
        h = w = self.res
        y = self.norm1(x).view(b, h, w, c)
        if self.shift:
            y = torch.roll(y, shifts=(-self.shift, -self.shift), dims=(1, 2))
        y = self.attn(window_partition(y, self.ws), self.attn_mask)
        y = window_reverse(y, self.ws, h, w)
        if self.shift:
            y = torch.roll(y, shifts=(self.shift, self.shift), dims=(1, 2))
        x = x + y.reshape(b, l, c)
        return x + self.mlp(self.norm2(x))


class PatchMerging(nn.Module):
    def __init__(self, dim: int, res: int):
        super().__init__()
        self.res = res
        self.reduction = nn.Linear(4 * dim, 2 * dim, bias=False)
        self.norm = nn.LayerNorm(4 * dim)

    def forward(self, x):
        b, _, c = x.shape
        x = x.view(b, self.res, self.res, c)
        x = torch.cat(
            [x[:, 0::2, 0::2], x[:, 1::2, 0::2], x[:, 0::2, 1::2], x[:, 1::2, 1::2]], -1
        )
        return self.reduction(self.norm(x.view(b, -1, 4 * c)))


class PatchExpand(nn.Module):
    """Linear C -> scale^2 * C/2... as the reference: expand, reshape the flat buffer, norm.

    `scale` 2: Linear C->2C, tokens x 2C read as (4 tokens) x C/2, LayerNorm(C/2).
    `scale` 4 (`up`): Linear C->16C, tokens x 16C read as (16 tokens) x C, LayerNorm(C).
    So token t's outputs are the flat tokens 4t..4t+3 (16t..16t+15): not its own 2x2 (4x4)
    neighbourhood. `shuffle` places them there instead (a pixel shuffle); that variant is
    not the reference's and needs an engine that knows the layout.
    """

    def __init__(self, dim: int, scale: int, shuffle: bool = False):
        super().__init__()
        out = 2 * dim if scale == 2 else 16 * dim
        self.scale = scale
        self.shuffle = shuffle
        self.out_dim = dim // 2 if scale == 2 else dim
        self.expand = nn.Linear(dim, out, bias=False)
        self.norm = nn.LayerNorm(self.out_dim)

    def forward(self, x):
        b, l, _ = x.shape
        y = self.expand(x)
        if self.shuffle:
            # Pixel shuffle (Swin-Unet's rearrange 'b h w (p1 p2 c) -> b (h p1) (w p2) c').
            h = int(round(l**0.5))
            s = self.scale
            y = y.view(b, h, h, s, s, self.out_dim).permute(0, 1, 3, 2, 4, 5)
        return self.norm(y.reshape(b, -1, self.out_dim))


class PatchEmbed(nn.Module):
    def __init__(self, in_chans: int, dim: int):
        super().__init__()
        self.proj = nn.Conv2d(in_chans, dim, PATCH, PATCH)
        self.norm = nn.LayerNorm(dim)

    def forward(self, x):
        return self.norm(self.proj(x).flatten(2).transpose(1, 2))


class BasicLayer(nn.Module):
    """An encoder stage: blocks, then PatchMerging except for the last stage."""

    def __init__(self, dim: int, res: int, depth: int, heads: int, downsample: bool):
        super().__init__()
        self.blocks = nn.ModuleList(SwinBlock(dim, res, heads, i % 2 == 1) for i in range(depth))
        self.downsample = PatchMerging(dim, res) if downsample else None


class BasicLayerUp(nn.Module):
    """A decoder stage: blocks, then PatchExpand except for the last stage."""

    def __init__(self, dim: int, res: int, depth: int, heads: int, upsample: bool,
                 shuffle: bool = False):
        super().__init__()
        self.blocks = nn.ModuleList(SwinBlock(dim, res, heads, i % 2 == 1) for i in range(depth))
        self.upsample = PatchExpand(dim, 2, shuffle) if upsample else None


class TFGrasp(nn.Module):
    """The network; `forward` returns (pos, cos, sin, width), each (B, 1, 224, 224)."""

    def __init__(self, in_chans: int = 1, embed_dim: int = 48, shuffle: bool = False):
        super().__init__()
        self.in_chans = in_chans
        self.embed_dim = embed_dim
        if shuffle:
            # Marks the layout in the state_dict; the reference layout has no such key.
            self.register_buffer(SHUFFLE_KEY, torch.ones(1))
        n = len(DEPTHS)
        res0 = IMG // PATCH
        self.patch_embed = PatchEmbed(in_chans, embed_dim)
        self.layers = nn.ModuleList(
            BasicLayer(embed_dim * 2**i, res0 // 2**i, DEPTHS[i], HEADS[i], i < n - 1)
            for i in range(n)
        )
        self.norm = nn.LayerNorm(embed_dim * 2 ** (n - 1))
        ups = []
        cats = []
        for i in range(n):
            dim = embed_dim * 2 ** (n - 1 - i)
            if i == 0:
                ups.append(PatchExpand(dim, 2, shuffle))
                cats.append(nn.Identity())
            else:
                ups.append(
                    BasicLayerUp(dim, res0 // 2 ** (n - 1 - i), DEPTHS[n - 1 - i],
                                 HEADS[n - 1 - i], i < n - 1, shuffle)
                )
                cats.append(nn.Linear(2 * dim, dim))
        self.layers_up = nn.ModuleList(ups)
        self.concat_back_dim = nn.ModuleList(cats)
        self.norm_up = nn.LayerNorm(embed_dim)
        self.up = PatchExpand(embed_dim, 4, shuffle)
        self.pos_output = nn.Conv2d(embed_dim, 1, 1, bias=False)
        self.cos_output = nn.Conv2d(embed_dim, 1, 1, bias=False)
        self.sin_output = nn.Conv2d(embed_dim, 1, 1, bias=False)
        self.width_output = nn.Conv2d(embed_dim, 1, 1, bias=False)
        self.apply(_init)

    def forward(self, x, record: dict | None = None):
        """The four maps; `record`, if given, receives the fixture-named activations."""

        def rec(name, t):
            if record is not None:
                record[name] = t
            return t

        x = rec("patch_embed", self.patch_embed(x))
        skips = []
        for i, layer in enumerate(self.layers):
            skips.append(x)
            for j, blk in enumerate(layer.blocks):
                x = rec(f"enc{i}.block{j}", blk(x))
            if layer.downsample is not None:
                x = rec(f"enc{i}.downsample", layer.downsample(x))
        x = rec("bottleneck_norm", self.norm(x))
        for i, layer in enumerate(self.layers_up):
            if i == 0:
                x = rec("dec0.expand", layer(x))
                continue
            x = torch.cat([x, skips[len(skips) - 1 - i]], -1)
            x = rec(f"dec{i}.concat_linear", self.concat_back_dim[i](x))
            for j, blk in enumerate(layer.blocks):
                x = rec(f"dec{i}.block{j}", blk(x))
            if layer.upsample is not None:
                x = rec(f"dec{i}.expand", layer.upsample(x))
        x = rec("norm_up", self.norm_up(x))
        b = x.shape[0]
        x = self.up(x).view(b, IMG, IMG, self.embed_dim).permute(0, 3, 1, 2)
        pos = rec("pos", self.pos_output(x))
        cos = rec("cos", self.cos_output(x))
        sin = rec("sin", self.sin_output(x))
        width = rec("width", self.width_output(x))
        return pos, cos, sin, width


def _init(m: nn.Module) -> None:
    """The reference's initialisation: truncated normal 0.02 for Linear, LayerNorm 1/0."""
    if isinstance(m, nn.Linear):
        nn.init.trunc_normal_(m.weight, std=0.02)
        if m.bias is not None:
            nn.init.zeros_(m.bias)
    elif isinstance(m, nn.LayerNorm):
        nn.init.ones_(m.weight)
        nn.init.zeros_(m.bias)


def fold_input_scale(state_dict: dict, scale: float) -> dict:
    """The state_dict of a network trained on `scale * input`, as one taking `input`.

    The patch embedding is linear in its input, so `conv(scale * x) = (scale * W) x + b`
    exactly; training on scaled input is only a reparametrisation that lets the small
    depth relief (centimetres, after `clip(d - mean, -1, 1)` in metres) reach the
    network at a usable size.
    """
    out = dict(state_dict)
    out["patch_embed.proj.weight"] = state_dict["patch_embed.proj.weight"] * scale
    return out


def mark_input(state_dict: dict, input: str) -> dict:
    """The exported state_dict of a network trained on `input` (`data.INPUT`: "mean" or
    "table"): with `TABLE_KEY` for "table"."""
    out = dict(state_dict)
    if input == "table":
        out[TABLE_KEY] = torch.ones(1)
    return out


def input_of(state_dict: dict) -> str:
    """The input ("mean" or "table") an exported state_dict was trained on."""
    return "table" if TABLE_KEY in state_dict else "mean"


def network_state(state_dict: dict) -> dict:
    """An exported state_dict without the input marker: what `TFGrasp.load_state_dict` takes."""
    return {k: v for k, v in state_dict.items() if k != TABLE_KEY}


def is_shuffle(state_dict: dict) -> bool:
    """Whether a state_dict is of the pixel-shuffle PatchExpand variant."""
    return SHUFFLE_KEY in state_dict


def config_of(state_dict: dict) -> tuple[int, int]:
    """(in_chans, embed_dim) of a TF-Grasp state_dict, from the patch embedding's shape."""
    w = state_dict["patch_embed.proj.weight"]
    return int(w.shape[1]), int(w.shape[0])


def load(path: str) -> TFGrasp:
    """A network with the weights of a state_dict file (.pt or .safetensors), loaded strictly;
    its `input` attribute names the input it was trained on (`input_of`)."""
    if str(path).endswith(".safetensors"):
        from safetensors.torch import load_file

        sd = load_file(str(path))
    else:
        sd = torch.load(path, map_location="cpu", weights_only=True)
        if "model" in sd and isinstance(sd["model"], dict):
            sd = sd["model"]
    in_chans, embed = config_of(sd)
    net = TFGrasp(in_chans, embed, shuffle=is_shuffle(sd))
    net.load_state_dict(network_state(sd), strict=True)
    net.input = input_of(sd)
    return net
