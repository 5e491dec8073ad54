"""recipes/paper/bpql_reference.py reads a curve's value back from its pixels, and refuses an image
it was not measured on."""

import pytest
from PIL import Image, ImageDraw
from _recipes import load_recipe


def _plot(path, size=(1130, 641)):
    ref = load_recipe("paper/bpql_reference")
    img = Image.new("RGB", size, "white")
    d = ImageDraw.Draw(img)
    for p in ref.PANELS.values():
        top, bottom = p["rows"]
        for c in p["grid_cols"]:
            d.line([(c, top), (c, bottom)], fill=(200, 200, 200))
        for r in p["grid_rows"]:
            d.line([(p["grid_cols"][0] - 40, r), (p["grid_cols"][-1], r)], fill=(200, 200, 200))
    hc, ip = ref.PANELS["HalfCheetah-v5"], ref.PANELS["InvertedPendulum-v5"]
    y = round(hc["y0"] - 2000 * hc["y_scale"])  # BPQL (red) flat at a return of 2000
    d.line([(hc["grid_cols"][0], y), (hc["grid_cols"][-1], y)], fill=(214, 39, 40), width=2)
    y = round(ip["y0"] - 500 * ip["y_scale"])  # Augmented SAC (green) flat at 500
    d.line([(ip["grid_cols"][0] - 40, y), (ip["grid_cols"][-1], y)], fill=(44, 160, 44), width=2)
    img.save(path)
    return ref


def test_reads_the_value_of_each_curve_back(tmp_path):
    ref = _plot(tmp_path / "plot.png")
    out = ref.read(tmp_path / "plot.png")
    hc = out["HalfCheetah-v5"]["curves"]
    assert all(abs(v - 2000) <= 30 for v in hc["BPQL"].values())
    assert all(v is None for v in hc["Augmented SAC"].values())
    ip = out["InvertedPendulum-v5"]["curves"]
    assert all(abs(v - 500) <= 6 for v in ip["Augmented SAC"].values())
    assert all(v is None for v in ip["BPQL"].values())


def test_refuses_another_image(tmp_path):
    ref = load_recipe("paper/bpql_reference")
    Image.new("RGB", (800, 600), "white").save(tmp_path / "small.png")
    with pytest.raises(ValueError, match="1130 x 641"):
        ref.read(tmp_path / "small.png")
    Image.new("RGB", (1130, 641), "white").save(tmp_path / "blank.png")
    with pytest.raises(ValueError, match="no grid line"):
        ref.read(tmp_path / "blank.png")
