"""Pixel reading: formats, bit depths, saturation, sRGB decoding, exposure, gray/alpha."""

import numpy as np
import OpenImageIO as oiio
import pytest

from capture_fixtures import (H, W, default_entries, ramp, write_capture, write_exr_raw,
                              write_oiio)
from ist_addon import imageio
from ist_addon.capture import load_capture, read_image


def _one_image_capture(tmp_path, arr, ext, **extra):
    es = default_entries(n=1, ext=ext)
    for k in ("exposure",):
        if k in extra:
            es[0][k] = extra.pop(k)
    d = write_capture(tmp_path / "cap", entries=es, images={es[0]["file"]: arr},
                      manifest_extra=extra)
    cap = load_capture(d)
    return cap, cap.entries[0]


def _srgb_ref(v):
    v = np.asarray(v, dtype=np.float64)
    return np.where(v <= 0.04045, v / 12.92, ((v + 0.055) / 1.055) ** 2.4)


def test_srgb_decoding_8bit(tmp_path):
    codes = np.arange(W * H * 3, dtype=np.int64).reshape(H, W, 3) * 254 // (W * H * 3 - 1)
    codes[0, 0] = [0, 10, 128]
    cap, e = _one_image_capture(tmp_path, codes.astype(np.uint8), "png", color_space="srgb")
    rgb, valid = read_image(cap, e)
    assert rgb.dtype == np.float32 and rgb.shape == (H, W, 3)
    np.testing.assert_allclose(rgb, _srgb_ref(codes / 255.0), rtol=2e-6, atol=1e-7)
    # Hand values of the IEC 61966-2-1 curve (linear segment below 0.04045).
    np.testing.assert_allclose(rgb[0, 0], [0.0, (10 / 255) / 12.92, 0.2158605], rtol=1e-5)
    assert valid.all()


def test_srgb_curve_is_continuous_and_inverted():
    v = np.linspace(0, 1, 2001, dtype=np.float32)
    lin = imageio.srgb_to_linear(v)
    assert np.all(np.diff(lin) >= 0)
    np.testing.assert_allclose(imageio.linear_to_srgb(lin), v, atol=2e-6)
    np.testing.assert_allclose(imageio.srgb_to_linear([1.0]), [1.0], rtol=1e-6)


def test_linear_is_not_decoded_and_exposure_divides(tmp_path):
    img = ramp()
    cap, e = _one_image_capture(tmp_path, img, "exr", exposure=2.5)
    rgb, valid = read_image(cap, e)
    np.testing.assert_allclose(rgb, img / 2.5, rtol=1e-6)
    assert valid.all()                       # float images never saturate


def test_srgb_then_exposure(tmp_path):
    codes = (np.arange(H * W * 3).reshape(H, W, 3) % 200 + 20).astype(np.uint8)
    cap, e = _one_image_capture(tmp_path, codes, "png", color_space="srgb", exposure=4.0)
    rgb, _ = read_image(cap, e)
    np.testing.assert_allclose(rgb, _srgb_ref(codes / 255.0) / 4.0, rtol=2e-6)


def test_8bit_png_saturation(tmp_path):
    img = np.full((H, W, 3), 100, np.uint8)
    img[1, 2, 0] = 255
    img[3, 4, :] = 255
    img[5, 7, 2] = 254
    cap, e = _one_image_capture(tmp_path, img, "png")
    rgb, valid = read_image(cap, e)
    expect = img < 255
    assert np.array_equal(valid, expect)
    assert int((~valid).sum()) == 4
    assert rgb[5, 7, 2] == pytest.approx(254 / 255)


def test_16bit_png_precision_and_saturation(tmp_path):
    img = (ramp() * 30000).astype(np.uint16)
    img[0, 0] = [12345, 65534, 65535]
    img[2, 2, 1] = 65535
    img[4, 1] = [1, 255, 257]
    cap, e = _one_image_capture(tmp_path, img, "png")
    rgb, valid = read_image(cap, e)
    # Every 16-bit code survives exactly (no truncation to 8 bits).
    assert np.array_equal(np.rint(rgb.astype(np.float64) * 65535).astype(np.int64), img.astype(np.int64))
    assert np.array_equal(valid, img < 65535)
    assert int((~valid).sum()) == 2
    assert valid[4, 1].all()                    # 255 is not saturated in a 16-bit image
    data = imageio.read_pixels(e.file)
    assert data.header.format == "uint16" and data.raw_max == 65535


def test_gray_replicated_and_alpha_ignored(tmp_path):
    g = (np.arange(H * W).reshape(H, W) * 3 + 10).astype(np.uint8)
    g[0, 1] = 255
    cap, e = _one_image_capture(tmp_path, g, "png")
    rgb, valid = read_image(cap, e)
    for c in range(3):
        np.testing.assert_allclose(rgb[..., c], g / 255.0, rtol=1e-6)
        assert np.array_equal(valid[..., c], g < 255)

    ga = np.stack([g, np.zeros_like(g)], axis=2)        # gray + alpha 0 everywhere
    d2 = tmp_path / "ga"
    es = default_entries(n=1, ext="png")
    write_capture(d2, entries=es, images={es[0]["file"]: ga})
    cap2 = load_capture(d2)
    rgb2, valid2 = read_image(cap2, cap2.entries[0])
    np.testing.assert_array_equal(rgb2, rgb)
    np.testing.assert_array_equal(valid2, valid)

    rgba = np.concatenate([np.stack([g, g // 2, g // 3], axis=2), np.full((H, W, 1), 255, np.uint8)], axis=2)
    d3 = tmp_path / "rgba"
    write_capture(d3, entries=es, images={es[0]["file"]: rgba})
    cap3 = load_capture(d3)
    rgb3, valid3 = read_image(cap3, cap3.entries[0])
    assert rgb3.shape == (H, W, 3)
    np.testing.assert_allclose(rgb3[..., 1], (g // 2) / 255.0, rtol=1e-6)
    assert valid3[..., 1:].all()                # the opaque alpha (255) is not a saturated colour


def test_exr_single_channel_and_rgb(tmp_path):
    y = ramp()[..., 0] * 7.0
    cap, e = _one_image_capture(tmp_path, y, "exr")
    rgb, valid = read_image(cap, e)
    for c in range(3):
        np.testing.assert_array_equal(rgb[..., c], y)
    assert valid.all()


def test_hdr_tiff_jpeg(tmp_path):
    img = ramp(scale=3.0)
    # Radiance HDR (RGBE: about 1% precision).
    cap, e = _one_image_capture(tmp_path / "hdr", img, "hdr")
    rgb, valid = read_image(cap, e)
    # RGBE shares one exponent per pixel: error relative to the largest channel.
    assert np.all(np.abs(rgb - img) <= 0.01 * img.max(axis=2, keepdims=True))
    assert valid.all()
    # Float TIFF: exact.
    cap, e = _one_image_capture(tmp_path / "tf", img, "tif")
    rgb, _ = read_image(cap, e)
    np.testing.assert_array_equal(rgb, img)
    # 16-bit TIFF: codes exact, 65535 saturated.
    t16 = (ramp() * 50000).astype(np.uint16)
    t16[3, 3, 2] = 65535
    cap, e = _one_image_capture(tmp_path / "t16", t16, "tiff")
    rgb, valid = read_image(cap, e)
    assert np.array_equal(np.rint(rgb * 65535.0).astype(np.uint16), t16)
    assert np.array_equal(valid, t16 < 65535)
    # JPEG: lossy, so a flat image; white is saturated.
    jp = np.full((16, 16, 3), 120, np.uint8)
    jp[:, 8:] = 255
    es = default_entries(n=1, ext="jpg")
    d = write_capture(tmp_path / "jpg", entries=es, images={es[0]["file"]: jp})
    cap = load_capture(d)
    rgb, valid = read_image(cap, cap.entries[0])
    assert (cap.width, cap.height) == (16, 16)
    np.testing.assert_allclose(rgb[:, :6], 120 / 255.0, atol=3 / 255)
    assert not valid[:, 10:].any() and valid[:, :6].all()


def test_mask_read(tmp_path):
    m = np.full((H, W), 255, np.uint8)
    m[0, :] = 0
    m[:, 0] = 0
    d = write_capture(tmp_path / "cap", manifest_extra={"mask": "mask.png"})
    write_oiio(d / "mask.png", m)
    cap = load_capture(d)
    assert cap.mask.shape == (H, W) and cap.mask.dtype == bool
    assert np.array_equal(cap.mask, m > 0)
    cap2 = load_capture(write_capture(tmp_path / "nomask"))
    assert cap2.mask.all() and cap2.mask.shape == (H, W)


def test_write_exr_and_png_roundtrip_atomic(tmp_path):
    a = ramp(scale=5.0)
    p = tmp_path / "leaf.exr"
    p.write_bytes(b"old")
    imageio.write_exr(p, a)
    inp = oiio.ImageInput.open(str(p))
    assert inp.spec().format == oiio.FLOAT
    np.testing.assert_array_equal(inp.read_image("float"), a)
    inp.close()
    imageio.write_exr(tmp_path / "y.exr", a[..., 0])
    assert imageio.read_pixels(tmp_path / "y.exr").header.channelnames == ("Y",)
    v = np.linspace(0, 1, H * W).reshape(H, W)
    imageio.write_png(tmp_path / "g16.png", v, bits=16)
    back = imageio.read_pixels(tmp_path / "g16.png")
    assert back.header.format == "uint16"
    np.testing.assert_allclose(back.rgb[..., 0], np.rint(v * 65535) / 65535, atol=1e-7)
    imageio.write_png(tmp_path / "c8.png", (ramp() * 200).astype(np.uint8))
    assert imageio.read_header(tmp_path / "c8.png").format == "uint8"
    assert sorted(x.name for x in tmp_path.iterdir()) == ["c8.png", "g16.png", "leaf.exr", "y.exr"]
    with pytest.raises(ValueError):
        imageio.write_exr(tmp_path / "bad.exr", np.zeros((2, 2, 2)))
    assert not (tmp_path / "bad.exr").exists()


def _write_half_exr(path, a):
    import OpenEXR
    path.parent.mkdir(parents=True, exist_ok=True)
    hdr = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with OpenEXR.File(hdr, {"RGB": np.ascontiguousarray(a, dtype=np.float16)}) as f:
        f.write(str(path))


def test_half_exr_read_natively_matches_oiio_float_decode(tmp_path):
    """Half images are decoded at their type and widened by numpy: bit-identical to
    OpenImageIO's own float conversion, incl. subnormals, 0 and the largest half."""
    a = ramp(scale=5.0).astype(np.float16)
    a[0, 0] = [0.0, 6.0e-8, 65504.0]                     # zero, subnormal, max half
    es = default_entries(n=1, ext="exr")
    d = tmp_path / "cap"
    write_capture(d, entries=es, images={})
    _write_half_exr(d / es[0]["file"], a)
    cap = load_capture(d)
    rgb, valid = read_image(cap, cap.entries[0])
    inp = oiio.ImageInput.open(str(cap.entries[0].file))
    assert str(inp.spec().format) == "half"
    ref = np.asarray(inp.read_image(0, 0, 0, 3, "float")).reshape(H, W, 3)
    inp.close()
    assert rgb.dtype == np.float32 and rgb.flags.c_contiguous and rgb.flags.writeable
    assert np.array_equal(rgb.view(np.uint32), ref.view(np.uint32))
    data = imageio.read_pixels(cap.entries[0].file)
    assert data.raw_max == 65504.0 and data.linear_ok
    # float images: a shared read-only all-True mask (no saturation in float formats)
    assert valid.all() and not valid.flags.writeable
    with pytest.raises(ValueError):
        valid[0, 0, 0] = False


@pytest.mark.parametrize("bad, text", [
    ({(1, 1, 0): np.inf, (2, 2, 2): -np.inf}, "2 infinite"),
    ({(0, 0, 0): np.nan, (3, 1, 1): -2.0, (4, 4, 0): np.inf}, "1 NaN, 1 infinite, 1 negative"),
    ({(0, 1, 2): -0.0}, None),                            # -0 is not negative
])
def test_float_image_checks_one_pass(tmp_path, bad, text):
    """min/max decide; on failure the counts come from check_linear (half and float)."""
    from ist_addon.errors import ISTError
    for kind in ("float", "half"):
        img = ramp()
        for idx, v in bad.items():
            img[idx] = v
        es = default_entries(n=1, ext="exr")
        d = tmp_path / kind
        write_capture(d, entries=es, images={})
        if kind == "half":
            _write_half_exr(d / es[0]["file"], img)
        else:
            write_exr_raw(d / es[0]["file"], img)
        cap = load_capture(d)
        data = imageio.read_pixels(cap.entries[0].file)
        finite = np.isfinite(img)
        assert data.raw_max == pytest.approx(float(np.max(img[finite])), rel=1e-3)
        if text is None:
            assert data.linear_ok
            rgb, _ = read_image(cap, cap.entries[0])
            assert np.array_equal(np.signbit(rgb), np.signbit(img.astype(np.float32)))
        else:
            assert not data.linear_ok
            with pytest.raises(ISTError, match=text):
                read_image(cap, cap.entries[0])
