"""Training augmentations and test-time protocols."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from gwcnet.data import transforms as T


def _sample(h=40, w=60, seed=0, disp_value=None):
    g = torch.Generator().manual_seed(seed)
    disp = torch.rand(h, w, generator=g) * 10 + 1 if disp_value is None else torch.full(
        (h, w), float(disp_value))
    return {"left": torch.rand(3, h, w, generator=g), "right": torch.rand(3, h, w, generator=g),
            "disp": disp, "valid": torch.rand(h, w, generator=g) > 0.3, "name": "x"}


def test_normalize_roundtrip_and_values():
    img = torch.rand(3, 4, 5)
    n = T.normalize(img)
    assert n[0, 0, 0] == pytest.approx((img[0, 0, 0] - 0.485) / 0.229)
    torch.testing.assert_close(T.denormalize(n), img)


def test_random_crop_pads_small_inputs_and_is_seeded():
    s = _sample(40, 60)
    t = T.RandomCrop(32, 48)
    a = t(s, np.random.default_rng(1))
    b = t(s, np.random.default_rng(1))
    assert a["left"].shape == (3, 32, 48) and a["disp"].shape == (32, 48)
    assert torch.equal(a["left"], b["left"])
    # The crop is a window of the input: find it.
    found = any(torch.equal(a["disp"], s["disp"][y:y + 32, x:x + 48])
                for y in range(9) for x in range(13))
    assert found
    big = T.RandomCrop(48, 64)(s, np.random.default_rng(0))
    assert big["left"].shape == (3, 48, 64) and "pad" not in big
    assert not big["valid"][40:].any() and (big["disp"][:, 60:] == 0).all()


def test_random_scale_scales_disparity():
    s = _sample(40, 60, disp_value=8.0)
    s["valid"][:] = True
    out = T.RandomScale(0.5, 0.5)(s, np.random.default_rng(0))
    assert out["left"].shape == (3, 20, 30)
    assert torch.allclose(out["disp"], torch.full((20, 30), 4.0))
    sparse = _sample(40, 60)
    out = T.RandomScale(2.0, 2.0)(sparse, np.random.default_rng(0))
    assert out["disp"].shape == (80, 120)
    # Nearest neighbour: every value is an input value times 2 (or 0 where invalid).
    src = set((sparse["disp"][sparse["valid"]] * 2).tolist())
    assert set(out["disp"][out["valid"]].tolist()) <= src
    assert (out["disp"][~out["valid"]] == 0).all()


def test_color_jitter_symmetric_and_asymmetric():
    s = _sample()
    s["right"] = s["left"].clone()
    sym = T.ColorJitter()(s, np.random.default_rng(0))
    assert torch.equal(sym["left"], sym["right"]) and not torch.equal(sym["left"], s["left"])
    asym = T.ColorJitter(asymmetric_prob=1.0)(s, np.random.default_rng(0))
    assert not torch.equal(asym["left"], asym["right"])
    assert 0.0 <= asym["right"].min() and asym["right"].max() <= 1.0


def test_eraser_changes_only_the_right_view():
    s = _sample(64, 128)
    out = T.RandomEraser(prob=1.0, max_count=1, size=(10, 20))(s, np.random.default_rng(0))
    assert torch.equal(out["left"], s["left"]) and torch.equal(out["disp"], s["disp"])
    changed = (out["right"] != s["right"]).any(0)
    assert 100 <= int(changed.sum()) <= 400  # one 10..20 x 10..20 rectangle
    rows, cols = changed.nonzero(as_tuple=True)
    mean = s["right"].mean(dim=(1, 2))
    torch.testing.assert_close(out["right"][:, rows[0], cols[0]], mean)


def test_test_protocols():
    s = _sample(376, 1241)
    kitti = T.eval_transform("kitti")(s, np.random.default_rng(0))
    assert kitti["left"].shape == (3, 384, 1248) and kitti["pad"].tolist() == [8, 0, 0, 7]
    # Top/right zero padding after normalisation; the content is the normalised input.
    assert (kitti["left"][:, :8] == 0).all() and (kitti["left"][:, :, 1241:] == 0).all()
    torch.testing.assert_close(kitti["left"][:, 8:, :1241], T.normalize(s["left"]))
    assert torch.equal(kitti["disp"][8:, :1241], s["disp"]) and not kitti["valid"][:8].any()
    sf = _sample(540, 960)
    out = T.eval_transform("sceneflow")(sf, np.random.default_rng(0))
    assert out["left"].shape == (3, 512, 960) and torch.equal(out["disp"], sf["disp"][28:])
    p16 = T.eval_transform("pad16")(_sample(33, 50), np.random.default_rng(0))
    assert p16["left"].shape == (3, 48, 64) and p16["pad"].tolist() == [15, 0, 0, 14]
    with pytest.raises(ValueError, match="larger"):
        T.eval_transform("kitti")(_sample(400, 100), np.random.default_rng(0))
    with pytest.raises(ValueError, match="protocol"):
        T.eval_transform("nope")


def test_train_transform_pipeline():
    t = T.train_transform((32, 48), color_jitter=True, asymmetric=0.5, eraser=0.5,
                          scale=(0.8, 1.2))
    names = [type(x).__name__ for x in t.transforms]
    assert names == ["RandomScale", "RandomCrop", "ColorJitter", "RandomEraser", "Normalize"]
    out = t(_sample(40, 60), np.random.default_rng(0))
    assert out["left"].shape == (3, 32, 48)
    assert out["left"].min() < 0  # normalised
    with pytest.raises(ValueError, match="multiples of 16"):
        T.train_transform((30, 48))
    assert T.parse_size("256x512") == (256, 512)
    with pytest.raises(ValueError, match="HEIGHTxWIDTH"):
        T.parse_size("256", "--crop")
