"""GwcNet: Group-wise Correlation Stereo Network (Guo et al., CVPR 2019).

Architecture-exact with the authors' released code (module names and parameter shapes match
their checkpoints, so these load with no missing or unexpected keys), written from the paper and
the architecture description:

1. Feature extraction (a PSMNet-style ResNet without SPP), shared by both images: 1/4
   resolution, 320 channels (layer2, layer3 and layer4 concatenated); GwcNet-gc adds ``lastconv``
   compressing them to 12 channels for the concatenation volume.
2. Cost volume at 1/4 resolution with maxdisp // 4 planes: group-wise correlation with 40
   groups (GwcNet-g), or that plus the 24-channel concatenation volume (GwcNet-gc).
3. 3D aggregation: ``dres0``/``dres1`` (with a residual) and three stacked hourglasses
   ``dres2``..``dres4``.
4. Output modules ``classif0``..``classif3``: a one-channel cost, trilinearly upsampled to
   [maxdisp, H, W], softmax over disparity and soft-argmin regression.

Reduced variants (the paper's Figure 3): ``base_channels`` (default 32) is the width of the 3D
aggregation network: dres0/dres1 and the classifiers have ``base_channels`` channels and each
hourglass ``base_channels``, 2x and 4x that. The cost volume shrinks by the same factor
``base_channels / 32``: ``num_groups = max(1, 40 * base_channels // 32)`` and (GwcNet-gc)
``concat_channels = max(1, 12 * base_channels // 32)``, rounded down; both can be given
explicitly. The 2D feature extraction is unchanged (always 320 channels).
"""

from __future__ import annotations

import functools
import math
from typing import Dict, List, Optional, Tuple

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from . import graphs

from . import layers
from .layers import conv_bn
from .ops import IMPLS, Ops, get_ops

__all__ = [
    "GwcNet",
    "MODEL_NAMES",
    "build_model",
    "resolve_variant",
    "disparity_loss",
    "LOSS_WEIGHTS",
]

MODEL_NAMES = ("gwcnet-g", "gwcnet-gc")
DEFAULT_MAXDISP = 192
# Three stride-2 stages (input -> 1/4 features, then two more in the hourglass) whose outputs are
# added back to skip connections: sizes must divide by 16 for the shapes to line up.
SIZE_MULTIPLE = 16
FEATURE_CHANNELS = 320  # layer2 (64) + layer3 (128) + layer4 (128)
_PAPER_BASE_CHANNELS = 32
_PAPER_NUM_GROUPS = 40
_PAPER_CONCAT_CHANNELS = 12
LOSS_WEIGHTS = (0.5, 0.5, 0.7, 1.0)


def convbn(
    in_channels: int, out_channels: int, kernel_size: int, stride: int, pad: int, dilation: int
) -> nn.Sequential:
    """Conv2d (no bias) + BatchNorm2d; a dilated conv pads by its dilation to keep the size."""
    padding = dilation if dilation > 1 else pad
    return nn.Sequential(
        nn.Conv2d(
            in_channels,
            out_channels,
            kernel_size,
            stride=stride,
            padding=padding,
            dilation=dilation,
            bias=False,
        ),
        nn.BatchNorm2d(out_channels),
    )


def convbn_3d(
    in_channels: int, out_channels: int, kernel_size: int, stride: int, pad: int
) -> nn.Sequential:
    """Conv3d (no bias) + BatchNorm3d."""
    return nn.Sequential(
        nn.Conv3d(in_channels, out_channels, kernel_size, stride=stride, padding=pad, bias=False),
        nn.BatchNorm3d(out_channels),
    )


def _relu(block: nn.Module) -> nn.Sequential:
    return nn.Sequential(block, nn.ReLU(inplace=True))


class BasicBlock(nn.Module):
    """PSMNet-style residual block: conv-bn-relu, conv-bn, plus the (projected) input.

    Unlike a torchvision ResNet block there is no ReLU after the addition (as in the authors'
    code; the fixtures depend on it). [B, in, H, W] -> [B, out, H / stride, W / stride].
    """

    def __init__(self, in_channels: int, out_channels: int, stride: int, pad: int, dilation: int):
        super().__init__()
        self.conv1 = _relu(convbn(in_channels, out_channels, 3, stride, pad, dilation))
        self.conv2 = convbn(out_channels, out_channels, 3, 1, pad, dilation)
        if stride != 1 or in_channels != out_channels:
            self.downsample = nn.Sequential(
                nn.Conv2d(in_channels, out_channels, 1, stride=stride, bias=False),
                nn.BatchNorm2d(out_channels),
            )
        else:
            self.downsample = None

    def forward(self, x: Tensor) -> Tensor:
        out = self.conv2(self.conv1(x))
        out += x if self.downsample is None else self.downsample(x)
        return out

    def forward_fast(self, x: Tensor) -> Tensor:
        """:meth:`forward` on the fast path (see :mod:`gwcnet.model.layers`)."""
        shortcut = x if self.downsample is None else conv_bn(self.downsample, x)
        return conv_bn(self.conv2, conv_bn(self.conv1[0], x, relu=True), residual=shortcut)


def _make_layer(
    in_channels: int, out_channels: int, blocks: int, stride: int, pad: int, dilation: int
) -> nn.Sequential:
    layers = [BasicBlock(in_channels, out_channels, stride, pad, dilation)]
    layers += [BasicBlock(out_channels, out_channels, 1, pad, dilation) for _ in range(blocks - 1)]
    return nn.Sequential(*layers)


_Features = Tuple[Tensor, Optional[Tensor]]


class FeatureExtraction(nn.Module):
    """Unary features at 1/4 resolution.

    [B, 3, H, W] -> (gwc_feature [B, 320, H/4, W/4], concat_feature [B, Cc, H/4, W/4] or None).
    """

    def __init__(self, concat_channels: int):
        super().__init__()
        # Set by GwcNet (see its ``fast`` and ``activation_checkpointing``).
        self.fast = True
        self.activation_checkpointing = False
        self.firstconv = nn.Sequential(
            *_relu(convbn(3, 32, 3, 2, 1, 1)),
            *_relu(convbn(32, 32, 3, 1, 1, 1)),
            *_relu(convbn(32, 32, 3, 1, 1, 1)),
        )
        self.layer1 = _make_layer(32, 32, 3, 1, 1, 1)
        self.layer2 = _make_layer(32, 64, 16, 2, 1, 1)
        self.layer3 = _make_layer(64, 128, 3, 1, 1, 1)
        self.layer4 = _make_layer(128, 128, 3, 1, 1, 2)
        if concat_channels:
            self.lastconv = nn.Sequential(
                *_relu(convbn(FEATURE_CHANNELS, 128, 3, 1, 1, 1)),
                nn.Conv2d(128, concat_channels, 1, stride=1, padding=0, bias=False),
            )
        else:
            self.lastconv = None

    def forward(self, x: Tensor) -> _Features:
        if self.fast:
            if self.activation_checkpointing:
                return layers.checkpoint(self, self.forward_fast, x)
            return self.forward_fast(x)
        x = self.layer1(self.firstconv(x))
        l2 = self.layer2(x)
        l3 = self.layer3(l2)
        l4 = self.layer4(l3)
        gwc_feature = torch.cat((l2, l3, l4), dim=1)
        concat_feature = None if self.lastconv is None else self.lastconv(gwc_feature)
        return gwc_feature, concat_feature

    def forward_fast(self, x: Tensor) -> _Features:
        """:meth:`forward` on the fast path: channels-last throughout."""
        first = self.firstconv  # conv-bn, relu, conv-bn, relu, conv-bn, relu
        for i in (0, 2, 4):
            x = conv_bn(first[i], x, relu=True)
        for block in self.layer1:
            x = block.forward_fast(x)
        feats = []
        for layer in (self.layer2, self.layer3, self.layer4):
            for block in layer:
                x = block.forward_fast(x)
            feats.append(x)
        gwc_feature = torch.cat(feats, dim=1)
        if self.lastconv is None:
            return gwc_feature, None
        return gwc_feature, self.lastconv[2](conv_bn(self.lastconv[0], gwc_feature, relu=True))


class Hourglass(nn.Module):
    """3D encoder-decoder with two stride-2 levels.

    [B, c, D, H, W] -> [B, c, D, H, W]; D, H, W must be multiples of 4.
    """

    def __init__(self, channels: int):
        super().__init__()
        c = channels
        self.conv1 = _relu(convbn_3d(c, 2 * c, 3, 2, 1))
        self.conv2 = _relu(convbn_3d(2 * c, 2 * c, 3, 1, 1))
        self.conv3 = _relu(convbn_3d(2 * c, 4 * c, 3, 2, 1))
        self.conv4 = _relu(convbn_3d(4 * c, 4 * c, 3, 1, 1))
        self.conv5 = nn.Sequential(
            nn.ConvTranspose3d(4 * c, 2 * c, 3, padding=1, output_padding=1, stride=2, bias=False),
            nn.BatchNorm3d(2 * c),
        )
        self.conv6 = nn.Sequential(
            nn.ConvTranspose3d(2 * c, c, 3, padding=1, output_padding=1, stride=2, bias=False),
            nn.BatchNorm3d(c),
        )
        self.redir1 = convbn_3d(c, c, 1, 1, 0)
        self.redir2 = convbn_3d(2 * c, 2 * c, 1, 1, 0)

    def forward(self, x: Tensor) -> Tensor:
        conv2 = self.conv2(self.conv1(x))
        conv4 = self.conv4(self.conv3(conv2))
        conv5 = F.relu(self.conv5(conv4) + self.redir2(conv2), inplace=True)
        return F.relu(self.conv6(conv5) + self.redir1(x), inplace=True)

    def forward_fast(self, x: Tensor) -> Tensor:
        """:meth:`forward` on the fast path. The redirections' 1x1 convolutions take the
        deconvolutions' outputs as their residual (the same sums, added the other way round),
        so the CPU fuses the addition and the ReLU into them."""
        conv2 = conv_bn(self.conv2[0], conv_bn(self.conv1[0], x, relu=True), relu=True)
        conv4 = conv_bn(self.conv4[0], conv_bn(self.conv3[0], conv2, relu=True), relu=True)
        conv5 = conv_bn(self.redir2, conv2, residual=conv_bn(self.conv5, conv4), relu=True)
        return conv_bn(self.redir1, x, residual=conv_bn(self.conv6, conv5), relu=True)


def _classifier(channels: int) -> nn.Sequential:
    return nn.Sequential(
        *_relu(convbn_3d(channels, channels, 3, 1, 1)),
        nn.Conv3d(channels, 1, 3, padding=1, stride=1, bias=False),
    )


class GwcNet(nn.Module):
    """GwcNet-g / GwcNet-gc.

    Build with :func:`build_model` (validates the arguments). Attributes ``name``, ``maxdisp``
    and ``variant`` (``base_channels``, ``num_groups``, ``concat_channels``) describe the
    network and are what :func:`gwcnet.save_model` records; ``impl`` ("fused" or "reference")
    selects the cost-volume operators and may be changed at any time, and so may

    * ``fast`` (default True): the fast path of :mod:`gwcnet.model.layers` (channels-last
      activations, fused BatchNorm + residual + ReLU, BatchNorm folded in eval mode); the
      same function as ``fast=False``, which runs the modules one by one as the authors do;
    * ``activation_checkpointing`` (default False, needs ``fast``): in training mode, the
      feature extraction, ``dres0``/``dres1``, each hourglass and each classifier keep only
      their inputs and recompute the rest in the backward (much less memory, about one more
      forward pass of time);
    * ``cuda_graphs`` (default False): eval-mode CUDA forwards without autograd are captured
      as CUDA graphs once per input size and replayed (see :mod:`gwcnet.model.graphs`).

    forward(left, right): [B, 3, H, W] each (H, W multiples of 16) -> list of [B, H, W]
    disparities: four (from ``classif0``..``classif3``) in training mode, the last one alone
    in eval mode; float64 in a float64 model, float32 otherwise (also under autocast).
    :meth:`disparity_and_entropy` (eval mode) also gives each pixel's softmax entropy.
    """

    def __init__(
        self,
        name: str,
        maxdisp: int,
        impl: str,
        base_channels: int,
        num_groups: int,
        concat_channels: int,
        fast: bool = True,
        activation_checkpointing: bool = False,
        cuda_graphs: bool = False,
    ):
        super().__init__()
        self.name = name
        self.maxdisp = maxdisp
        self.variant: Dict[str, int] = {
            "base_channels": base_channels,
            "num_groups": num_groups,
            "concat_channels": concat_channels,
        }
        self.impl = impl
        c = base_channels
        self.feature_extraction = FeatureExtraction(concat_channels)
        self.dres0 = nn.Sequential(
            *_relu(convbn_3d(num_groups + 2 * concat_channels, c, 3, 1, 1)),
            *_relu(convbn_3d(c, c, 3, 1, 1)),
        )
        self.dres1 = nn.Sequential(*_relu(convbn_3d(c, c, 3, 1, 1)), convbn_3d(c, c, 3, 1, 1))
        self.dres2 = Hourglass(c)
        self.dres3 = Hourglass(c)
        self.dres4 = Hourglass(c)
        self.classif0 = _classifier(c)
        self.classif1 = _classifier(c)
        self.classif2 = _classifier(c)
        self.classif3 = _classifier(c)
        self.fast = fast
        self.activation_checkpointing = activation_checkpointing
        self.cuda_graphs = cuda_graphs
        self._init_weights()

    @property
    def impl(self) -> str:
        """Name of the cost-volume operator implementation ("fused" or "reference")."""
        return self._ops.name

    @impl.setter
    def impl(self, value: str) -> None:
        self._ops: Ops = get_ops(value)

    def set_impl(self, impl: str) -> "GwcNet":
        """Switch the operator implementation in place; returns the model (for chaining)."""
        self.impl = impl
        return self

    @property
    def fast(self) -> bool:
        """Whether forward takes the fast path (see the class doc); may be changed any time."""
        return self.feature_extraction.fast

    @fast.setter
    def fast(self, value: bool) -> None:
        if not isinstance(value, bool):
            raise ValueError(f"fast must be True or False; got {value!r}")
        self.feature_extraction.fast = value

    @property
    def activation_checkpointing(self) -> bool:
        """Whether training-mode forwards use activation checkpointing (see the class doc)."""
        return self.feature_extraction.activation_checkpointing

    @activation_checkpointing.setter
    def activation_checkpointing(self, value: bool) -> None:
        if not isinstance(value, bool):
            raise ValueError(f"activation_checkpointing must be True or False; got {value!r}")
        self.feature_extraction.activation_checkpointing = value

    @property
    def num_groups(self) -> int:
        return self.variant["num_groups"]

    def extra_repr(self) -> str:
        variant = ", ".join(f"{k}={v}" for k, v in self.variant.items())
        flags = f", fast={self.fast}"
        flags += ", activation_checkpointing=True" if self.activation_checkpointing else ""
        flags += ", cuda_graphs=True" if self.cuda_graphs else ""
        return f"name={self.name!r}, maxdisp={self.maxdisp}, impl={self.impl!r}, {variant}{flags}"

    def _init_weights(self) -> None:
        # The authors' scheme. ConvTranspose3d is not a Conv3d subclass, so (as in their code)
        # the hourglass deconvolutions keep PyTorch's default init. There are no Linear layers.
        for m in self.modules():
            if isinstance(m, (nn.Conv2d, nn.Conv3d)):
                n = math.prod(m.kernel_size) * m.out_channels
                nn.init.normal_(m.weight, 0.0, math.sqrt(2.0 / n))
            elif isinstance(m, (nn.BatchNorm2d, nn.BatchNorm3d)):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)

    def _check_inputs(self, left: Tensor, right: Tensor) -> None:
        if left.dim() != 4 or left.shape[1] != 3:
            raise ValueError(f"left must be [B, 3, H, W]; got shape {list(left.shape)}")
        if right.shape != left.shape:
            raise ValueError(
                f"left and right must have the same shape; got {list(left.shape)} and "
                f"{list(right.shape)}"
            )
        h, w = left.shape[-2:]
        if h % SIZE_MULTIPLE or w % SIZE_MULTIPLE:
            raise ValueError(
                f"image height and width must be multiples of {SIZE_MULTIPLE}; got H={h}, W={w} "
                f"(pad them, e.g. to H={-(-h // SIZE_MULTIPLE) * SIZE_MULTIPLE}, "
                f"W={-(-w // SIZE_MULTIPLE) * SIZE_MULTIPLE})"
            )

    def _features(self, left: Tensor, right: Tensor) -> Tuple[_Features, _Features]:
        """((gwc, concat) of left, (gwc, concat) of right); see FeatureExtraction."""
        if self.feature_extraction.training:
            # BatchNorm batch statistics are per call: the authors run each image separately,
            # so batching left and right together would change the training-mode output.
            return self.feature_extraction(left), self.feature_extraction(right)
        # With running statistics every sample is independent: one pass over both images is
        # the same computation with better device utilisation.
        gwc, concat = self.feature_extraction(torch.cat((left, right), dim=0))
        # Sliced at the batch size, not chunk(2): the same views, but the split stays
        # symbolic under torch.export, so a dynamic batch does not specialise to the example.
        b = left.shape[0]
        concat_l, concat_r = (None, None) if concat is None else (concat[:b], concat[b:])
        return (gwc[:b], concat_l), (gwc[b:], concat_r)

    def forward(self, left: Tensor, right: Tensor) -> List[Tensor]:
        """left, right: [B, 3, H, W] -> list of [B, H, W] disparities (see the class doc)."""
        return self._dispatch(left, right, entropy=False)

    def disparity_and_entropy(self, left: Tensor, right: Tensor) -> Tuple[Tensor, Tensor]:
        """Eval mode: the disparity of :meth:`forward` and each pixel's softmax entropy.

        left, right: [B, 3, H, W] as for :meth:`forward` -> (disparity [B, H, W], entropy
        [B, H, W]), both float32 (float64 in a float64 model).  The entropy ``-sum_k p_k log
        p_k`` of the final head's distribution over the ``maxdisp`` planes is 0 for a certain
        pixel and ``log(maxdisp)`` for a uniform one: a confidence measure, without gradient.
        It comes from the same pass as the disparity (the fused head computes both at once).

        Raises:
            RuntimeError: the model is in training mode.
        """
        if self.training:
            raise RuntimeError("disparity_and_entropy needs eval mode (model.eval()): in "
                               "training mode the network has four heads")
        disparity, entropy = self._dispatch(left, right, entropy=True)
        return disparity, entropy

    def _dispatch(self, left: Tensor, right: Tensor, entropy: bool) -> List[Tensor]:
        """The forward, from a CUDA graph where ``cuda_graphs`` applies (see the class doc)."""
        self._check_inputs(left, right)
        forward = functools.partial(self._forward, entropy=entropy)
        if (self.cuda_graphs and left.is_cuda and not self.training
                and not torch.is_grad_enabled() and not torch.compiler.is_compiling()
                and not torch.jit.is_tracing()):
            return graphs.cache_for(self)(self, forward, left, right,
                                          variant="entropy" if entropy else "")
        return forward(left, right)

    def _forward(self, left: Tensor, right: Tensor, entropy: bool = False) -> List[Tensor]:
        """The outputs (see the class doc); with ``entropy`` (eval mode), [disparity,
        entropy] of the final head."""
        if self.fast:
            return self._forward_fast(left, right, entropy)
        if self.activation_checkpointing:
            raise ValueError(
            "activation_checkpointing=True needs fast=True (the fast path implements it)"
        )
        (gwc_l, concat_l), (gwc_r, concat_r) = self._features(left, right)
        volume = self._ops.cost_volume(
            gwc_l, gwc_r, self.maxdisp // 4, self.num_groups, concat_l, concat_r
        )
        cost0 = self.dres0(volume)
        cost0 = self.dres1(cost0) + cost0
        out1 = self.dres2(cost0)
        out2 = self.dres3(out1)
        out3 = self.dres4(out2)
        size = (left.shape[2], left.shape[3])
        if self.training:
            stages = zip(
                (self.classif0, self.classif1, self.classif2, self.classif3),
                (cost0, out1, out2, out3),
            )
        else:
            stages = [(self.classif3, out3)]
        if entropy:
            return list(self._ops.disparity_head(self.classif3(out3), self.maxdisp, size, True))
        return [self._ops.disparity_head(classif(x), self.maxdisp, size) for classif, x in stages]

    def _forward_fast(self, left: Tensor, right: Tensor, entropy: bool = False) -> List[Tensor]:
        """forward on the fast path: the 3D network channels-last from the volume on."""
        (gwc_l, concat_l), (gwc_r, concat_r) = self._features(left, right)
        volume = self._ops.cost_volume(
            gwc_l, gwc_r, self.maxdisp // 4, self.num_groups, concat_l, concat_r
        )
        run = layers.checkpoint if self.activation_checkpointing else _call
        cost0 = run((self.dres0, self.dres1), self._dres_fast, volume)
        out1 = run((self.dres2,), self.dres2.forward_fast, cost0)
        out2 = run((self.dres3,), self.dres3.forward_fast, out1)
        out3 = run((self.dres4,), self.dres4.forward_fast, out2)
        if self.training:
            stages = zip(
                (self.classif0, self.classif1, self.classif2, self.classif3),
                (cost0, out1, out2, out3),
            )
        else:
            stages = [(self.classif3, out3)]
        size = (left.shape[2], left.shape[3])
        if entropy:
            cost = _classifier_fast(self.classif3, out3)
            return list(self._ops.disparity_head(cost, self.maxdisp, size, True))
        return [
            self._ops.disparity_head(
                run((classif,), functools.partial(_classifier_fast, classif), x), self.maxdisp,
                size,
            )
            for classif, x in stages
        ]

    def _dres_fast(self, volume: Tensor) -> Tensor:
        """cost0 = dres1(dres0(volume)) + dres0(volume), fast path."""
        x = conv_bn(self.dres0[2], conv_bn(self.dres0[0], volume, relu=True), relu=True)
        return conv_bn(self.dres1[2], conv_bn(self.dres1[0], x, relu=True), residual=x)


def _call(modules: Tuple[nn.Module, ...], fn, *args: Tensor) -> Tensor:
    """The no-checkpointing stand-in for :func:`gwcnet.model.layers.checkpoint`."""
    return fn(*args)


def _classifier_fast(classif: nn.Sequential, x: Tensor) -> Tensor:
    """A classifier (conv-bn-relu, conv to one channel) on the fast path: [B, 1, D, H, W]."""
    return classif[2](conv_bn(classif[0], x, relu=True))


def resolve_variant(
    name: str,
    base_channels: int = _PAPER_BASE_CHANNELS,
    num_groups: Optional[int] = None,
    concat_channels: Optional[int] = None,
) -> Dict[str, int]:
    """Validate a model name and variant; fill in the scaled defaults.

    Returns ``{"base_channels", "num_groups", "concat_channels"}`` (concat_channels is 0 for
    GwcNet-g). See the module docstring for the scaling rule.
    """
    if name not in MODEL_NAMES:
        raise ValueError(f"name must be one of {', '.join(map(repr, MODEL_NAMES))}; got {name!r}")
    if not isinstance(base_channels, int) or base_channels < 1:
        raise ValueError(f"base_channels must be a positive int; got {base_channels!r}")
    if num_groups is None:
        num_groups = max(1, _PAPER_NUM_GROUPS * base_channels // _PAPER_BASE_CHANNELS)
        if FEATURE_CHANNELS % num_groups:
            raise ValueError(
                f"base_channels {base_channels} gives num_groups {num_groups} "
                f"(max(1, {_PAPER_NUM_GROUPS} * base_channels // {_PAPER_BASE_CHANNELS})), "
                f"which does not divide the {FEATURE_CHANNELS} feature channels; use "
                f"base_channels 32, 16, 8, 4, 2 or 1, or give num_groups (a divisor of "
                f"{FEATURE_CHANNELS})"
            )
    if not isinstance(num_groups, int) or num_groups < 1 or FEATURE_CHANNELS % num_groups:
        raise ValueError(
            f"num_groups must be a positive divisor of the {FEATURE_CHANNELS} feature channels; "
            f"got {num_groups!r}"
        )
    if name == "gwcnet-g":
        if concat_channels:
            raise ValueError(
                f"concat_channels must be 0 or None for 'gwcnet-g' (it has no concatenation "
                f"volume); got {concat_channels!r}"
            )
        concat_channels = 0
    else:
        if concat_channels is None:
            concat_channels = max(
                1, _PAPER_CONCAT_CHANNELS * base_channels // _PAPER_BASE_CHANNELS
            )
        if not isinstance(concat_channels, int) or concat_channels < 1:
            raise ValueError(
                f"concat_channels must be a positive int for 'gwcnet-gc'; got {concat_channels!r}"
            )
    return {
        "base_channels": base_channels,
        "num_groups": num_groups,
        "concat_channels": concat_channels,
    }


def build_model(
    name: str,
    maxdisp: int = DEFAULT_MAXDISP,
    impl: str = "fused",
    *,
    base_channels: int = _PAPER_BASE_CHANNELS,
    num_groups: Optional[int] = None,
    concat_channels: Optional[int] = None,
    fast: bool = True,
    activation_checkpointing: bool = False,
    cuda_graphs: bool = False,
) -> GwcNet:
    """Build a freshly initialised GwcNet (in training mode, on the CPU).

    Args:
        name: "gwcnet-g" (group-wise correlation volume) or "gwcnet-gc" (plus concatenation).
        maxdisp: disparity range of the output, a positive multiple of 16 (the authors use 192).
        impl: cost-volume operators, "fused" (compiled gwc_ops) or "reference" (plain PyTorch).
        base_channels: width of the 3D aggregation network (32 in the paper; 16, 8, 4, 2 for
            the reduced variants of its Figure 3).
        num_groups: correlation groups; default ``max(1, 40 * base_channels // 32)``.
        concat_channels: GwcNet-gc concatenation feature channels per image; default
            ``max(1, 12 * base_channels // 32)``.
        fast: the fast path (channels-last, fused BatchNorm; the same function); False runs
            the modules one by one. Also settable later as ``model.fast``.
        activation_checkpointing: activation checkpointing of the training-mode forward
            (less memory, more time; needs ``fast``). Also settable later as
            ``model.activation_checkpointing``.
        cuda_graphs: replay eval-mode CUDA inference from CUDA graphs captured per input size
            (see :mod:`gwcnet.model.graphs`). Also settable later as ``model.cuda_graphs``.

    Raises:
        ValueError: an unknown name or impl, or an invalid maxdisp / variant.
        ImportError: ``impl`` needs gwc_ops and it cannot be imported.
    """
    variant = resolve_variant(name, base_channels, num_groups, concat_channels)
    if not isinstance(maxdisp, int) or maxdisp < SIZE_MULTIPLE or maxdisp % SIZE_MULTIPLE:
        raise ValueError(
            f"maxdisp must be a positive multiple of {SIZE_MULTIPLE} (the 1/4-resolution volume "
            f"goes through two stride-2 levels); got {maxdisp!r}"
        )
    if impl not in IMPLS:
        raise ValueError(f"impl must be one of {', '.join(map(repr, IMPLS))}; got {impl!r}")
    if activation_checkpointing and not fast:
        raise ValueError(
            "activation_checkpointing=True needs fast=True (the fast path implements it)"
        )
    return GwcNet(name, maxdisp, impl, **variant, fast=fast,
                  activation_checkpointing=activation_checkpointing,
                  cuda_graphs=cuda_graphs)


def disparity_loss(
    preds: List[Tensor], gt: Tensor, maxdisp: int, weights: Tuple[float, ...] = LOSS_WEIGHTS
) -> Tensor:
    """The authors' training loss: weighted smooth-L1 over the four outputs.

    Args:
        preds: the training-mode outputs, a list of [B, H, W] disparities.
        gt: [B, H, W] ground-truth disparity; only pixels with 0 < gt < maxdisp count.
        maxdisp: the model's disparity range.
        weights: one weight per output (0.5, 0.5, 0.7, 1.0 in the paper).

    Returns:
        scalar ``sum_i w_i * mean_{valid} smooth_l1(pred_i - gt)``; 0 when no pixel is valid.
    """
    if len(preds) != len(weights):
        raise ValueError(f"expected {len(weights)} predictions (one per weight); got {len(preds)}")
    mask = (gt > 0) & (gt < maxdisp)
    # A masked sum instead of indexing with the mask: no host sync, and a batch without valid
    # pixels gives 0 rather than NaN. torch.where keeps invalid (possibly inf) gt out of both
    # the value and the gradient.
    count = mask.sum().clamp(min=1)
    total = gt.new_zeros(())
    for w, pred in zip(weights, preds):
        diff = torch.where(mask, pred - gt, 0.0)
        total = total + w * F.smooth_l1_loss(diff, torch.zeros_like(diff), reduction="sum") / count
    return total
