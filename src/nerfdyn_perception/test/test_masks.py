"""Object table validation, threshold semantics, the lookup-table fast path, post-processing."""

from __future__ import annotations

import colorsys

import cv2
import numpy as np
import pytest
import yaml

from nerfdyn_perception.masks import (
    LABEL_SCATTER,
    LABEL_VALUES,
    HsvRange,
    MaskConfig,
    Masker,
    TableError,
    classify_hsv,
    default_object_table_path,
    label_problem,
    labels_reference,
    load_object_table,
    parse_object_table,
)
from nerfdyn_sim.palette import OBJECT_COLORS, PUSHER_COLOR


@pytest.fixture(scope='module')
def table():
    return load_object_table()


@pytest.fixture(scope='module')
def masker(table):
    return Masker(table, MaskConfig(median_kernel=1))


def _rgb8(hue_deg: float, s: float, v: float) -> np.ndarray:
    return np.round(np.array(colorsys.hsv_to_rgb(hue_deg / 360.0, s, v)) * 255).astype(np.uint8)


# ---------------------------------------------------------------------- default table vs the sim palette
def test_default_table_follows_the_palette_order(table):
    palette = [PUSHER_COLOR, *OBJECT_COLORS]
    assert table.names == tuple(c.name for c in palette)
    assert table.roles == ('pusher',) + ('object',) * len(OBJECT_COLORS)
    assert table.pusher_label == 1
    assert table.overlaps() == []
    for entry, color in zip(table.entries, palette, strict=True):
        assert entry.rgb == pytest.approx(color.rgb, abs=1e-4)


@pytest.mark.parametrize('shade', [0.25, 0.5, 0.75, 1.0])
def test_each_palette_color_gets_its_own_label_under_shading(table, shade):
    # TinyRenderer's diffuse lighting scales RGB: hue and saturation stay, value drops.
    palette = [PUSHER_COLOR, *OBJECT_COLORS]
    pixels = np.stack([np.round(np.array(c.rgb) * shade * 255).astype(np.uint8) for c in palette])[None]
    labels = labels_reference(pixels, table, MaskConfig(1))
    assert labels[0].tolist() == list(range(1, len(palette) + 1))


def test_table_gray_white_and_black_are_background(table):
    pixels = np.array([[[153, 153, 153], [255, 255, 255], [240, 240, 235], [0, 0, 0], [20, 10, 10]]], np.uint8)
    assert labels_reference(pixels, table, MaskConfig(1)).tolist() == [[0, 0, 0, 0, 0]]


def test_red_wraps_around_hue_zero(table):
    red = table.label_of('red')
    # OpenCV hue = degrees / 2: red is [173, 7]; 8..10 lie in the gap before orange [11, 25].
    inside = [_rgb8(d, 0.9, 0.9) for d in (346, 350, 356, 0, 4, 10, 14)]
    gap = [_rgb8(d, 0.9, 0.9) for d in (17, 19)]
    labels = labels_reference(np.stack(inside + gap)[None], table, MaskConfig(1))[0]
    assert labels.tolist() == [red] * len(inside) + [0] * len(gap)


def test_hue_range_semantics_are_inclusive():
    r = HsvRange(h=(170, 5), s=(100, 200), v=(50, 255))
    hsv = np.array([[170, 100, 50], [179, 200, 255], [0, 150, 60], [5, 150, 60], [6, 150, 60], [169, 150, 60],
                    [0, 99, 60], [0, 201, 60], [0, 150, 49]], np.uint8)
    expected = [True, True, True, True, False, False, False, False, False]
    assert r.contains(hsv).tolist() == expected
    assert (r.mask(hsv[None]) > 0)[0].tolist() == expected


def test_first_matching_entry_wins():
    doc = {'objects': [
        {'name': 'wide', 'role': 'object', 'hsv': [{'h': [10, 30], 's': [100, 255], 'v': [0, 255]}]},
        {'name': 'narrow', 'role': 'object', 'hsv': [{'h': [20, 40]}]},
    ]}
    t = parse_object_table(doc)
    assert t.overlaps() == [('wide', 'narrow')]
    hsv = np.array([[[25, 200, 200], [35, 200, 200], [25, 50, 200]]], np.uint8)
    assert classify_hsv(hsv, t).tolist() == [[1, 2, 2]]


def test_several_ranges_per_entry():
    doc = {'objects': [{'name': 'two', 'role': 'object', 'hsv': [{'h': [10, 12]}, {'h': [100, 102], 's': [50, 60]}]}]}
    t = parse_object_table(doc)
    hsv = np.array([[[11, 0, 0], [101, 55, 0], [101, 61, 0], [50, 55, 0]]], np.uint8)
    assert classify_hsv(hsv, t).tolist() == [[1, 1, 0, 0]]


# ---------------------------------------------------------------------- fast path == reference
@pytest.mark.parametrize('encoding', ['rgb8', 'bgr8', 'rgba8', 'bgra8'])
def test_lookup_table_matches_the_cvtcolor_reference(masker, table, encoding):
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, size=(3, 37, 53, 3), dtype=np.uint8)
    # plus every palette color at random shades, so that most labels occur
    palette = np.array([c.rgb for c in (PUSHER_COLOR, *OBJECT_COLORS)])
    idx = rng.integers(0, len(palette), size=(3, 37, 26))
    rgb[:, :, :26] = np.round(palette[idx] * rng.uniform(0.2, 1.0, size=idx.shape + (1,)) * 255).astype(np.uint8)
    order = 'bgr' if encoding.startswith('bgr') else 'rgb'
    px = rgb[..., ::-1] if order == 'bgr' else rgb
    if encoding.endswith('a8'):
        px = np.concatenate([px, rng.integers(0, 256, size=px.shape[:3] + (1,), dtype=np.uint8)], axis=-1)
    fast = masker.raw_labels(px, order)
    ref = labels_reference(rgb, table, MaskConfig(1))
    assert fast.shape == (3, 37, 53)
    np.testing.assert_array_equal(fast, ref)
    assert len(np.unique(fast)) >= 8
    # single image, non-contiguous input
    np.testing.assert_array_equal(masker.raw_labels(px[1, :, ::2], order), ref[1, :, ::2])


def test_tiny_and_empty_images(masker, table):
    px = np.array([[[230, 23, 23]]], np.uint8)          # one red pixel: only the 'last pixel' path
    assert masker.raw_labels(px).tolist() == [[table.label_of('red')]]
    assert masker.labels(np.zeros((0, 5, 3), np.uint8)).shape == (0, 5)


def test_masker_rejects_bad_input(masker):
    with pytest.raises(ValueError, match='uint8'):
        masker.labels(np.zeros((4, 4, 3), np.float32))
    with pytest.raises(ValueError, match='expected'):
        masker.labels(np.zeros((4, 4, 2), np.uint8))
    with pytest.raises(ValueError, match='order'):
        masker.labels(np.zeros((4, 4, 3), np.uint8), order='hsv')


# ---------------------------------------------------------------------- post-processing
def test_median_removes_speckles_and_fills_pinholes(table):
    rgb = np.full((40, 40, 3), 153, np.uint8)
    blue = np.round(np.array(OBJECT_COLORS[6].rgb) * 255).astype(np.uint8)
    rgb[10:30, 10:30] = blue
    rgb[20, 20] = 153          # a one-pixel hole in the object
    rgb[3, 3] = blue           # an isolated speckle
    k = table.label_of('blue')
    raw = labels_reference(rgb, table, MaskConfig(1))
    assert raw[20, 20] == 0 and raw[3, 3] == k
    clean = Masker(table, MaskConfig(3)).labels(rgb)
    assert clean[20, 20] == k and clean[3, 3] == 0
    assert (clean == k).sum() == 20 * 20 - 4   # only the square's four corners are rounded off


def test_min_area_drops_small_components():
    doc = {'objects': [{'name': 'a', 'role': 'object', 'hsv': [{'h': [0, 179], 's': [100, 255]}], 'min_area': 10}]}
    t = parse_object_table(doc)
    hsv = np.zeros((20, 20, 3), np.uint8)
    hsv[..., 2] = 200
    hsv[2:5, 2:5, 1] = 200      # 9 px: dropped
    hsv[10:14, 10:14, 1] = 200  # 16 px: kept
    rgb = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)
    labels = labels_reference(rgb, t, MaskConfig(1))
    assert labels[2:5, 2:5].max() == 0
    assert (labels[10:14, 10:14] == 1).all()
    assert labels.sum() == 16


@pytest.mark.parametrize('k', [-1, 2, 17, 3.0, True])
def test_mask_config_rejects_bad_kernels(k):
    with pytest.raises(ValueError, match='median_kernel'):
        MaskConfig(median_kernel=k)


def test_auto_kernel_filters_camera_sized_images_only(table):
    auto = MaskConfig()
    assert auto.kernel_for(64, 64) == 1 and auto.kernel_for(239, 320) == 1
    assert auto.kernel_for(240, 320) == 3 and auto.kernel_for(480, 640) == 3
    assert MaskConfig(5).kernel_for(64, 64) == 5
    rgb = np.full((240, 320, 3), 153, np.uint8)
    rgb[100, 100] = np.round(np.array(OBJECT_COLORS[0].rgb) * 255)     # a speckle
    assert Masker(table).labels(rgb).max() == 0
    assert Masker(table).labels(rgb[:200]).max() == table.label_of('orange')


# ---------------------------------------------------------------------- validation
def _entry(**overrides):
    e = {'name': 'blob', 'role': 'object', 'hsv': [{'h': [10, 20], 's': [90, 255], 'v': [40, 255]}]}
    e.update(overrides)
    return e


@pytest.mark.parametrize(('doc', 'expected'), [
    ({}, "mapping with a list 'objects'"),
    ({'objects': []}, 'non-empty list'),
    ({'objects': [_entry()], 'colours': 1}, 'unknown top-level'),
    ({'objects': ['red']}, r'objects\[0\]: expected a mapping'),
    ({'objects': [_entry(name='')]}, r"objects\[0\]: field 'name'"),
    ({'objects': [_entry(), _entry(name='x', role='target')]}, r"objects\[1\] \('x'\): field 'role'"),
    ({'objects': [_entry(hsv=[])]}, r"\('blob'\): field 'hsv' must be a non-empty list"),
    ({'objects': [_entry(hsv=[{'h': [10, 180]}])]}, r"\('blob'\)\.hsv\[0\]\.h: 180 outside 0\.\.179"),
    ({'objects': [_entry(hsv=[{'h': [10, 20], 's': [200, 100]}])]}, r'hsv\[0\]\.s: lo 200 > hi 100'),
    ({'objects': [_entry(hsv=[{'h': [10, 20], 'v': [0, 256]}])]}, r'hsv\[0\]\.v: 256 outside 0\.\.255'),
    ({'objects': [_entry(hsv=[{'h': [10.5, 20]}])]}, r'hsv\[0\]\.h: expected \[lo, hi\] with two integers'),
    ({'objects': [_entry(hsv=[{'s': [1, 2]}])]}, r"hsv\[0\]: missing field 'h'"),
    ({'objects': [_entry(hsv=[{'h': [1, 2], 'hue': 3}])]}, r"hsv\[0\]: unknown key\(s\) \['hue'\]"),
    ({'objects': [_entry(min_aera=5)]}, r"\('blob'\): unknown field\(s\) \['min_aera'\]"),
    ({'objects': [_entry(min_area=-1)]}, r"field 'min_area' must be an integer >= 0"),
    ({'objects': [_entry(rgb=[1.0, 0.5])]}, r"field 'rgb' must be three numbers"),
    ({'objects': [_entry(), _entry()]}, r"objects\[1\]: duplicate name 'blob' \(also objects\[0\]\)"),
    ({'objects': [_entry(role='pusher'), _entry(name='b', role='pusher')]}, r"more than one entry has role 'pusher'"),
])
def test_table_validation_names_entry_and_field(doc, expected):
    with pytest.raises(TableError, match=expected) as info:
        parse_object_table(doc, 'my_table.yaml')
    assert str(info.value).startswith('my_table.yaml: ')


def test_table_file_errors(tmp_path):
    with pytest.raises(TableError, match='cannot read object table'):
        load_object_table(tmp_path / 'missing.yaml')
    bad = tmp_path / 'bad.yaml'
    bad.write_text('objects: [ {name: red\n')
    with pytest.raises(TableError, match='not valid YAML'):
        load_object_table(bad)


def test_table_round_trips_through_yaml(tmp_path, table):
    path = tmp_path / 't.yaml'
    path.write_text(table.to_yaml())
    again = load_object_table(path)
    assert again.entries == table.entries
    assert yaml.safe_load(default_object_table_path().read_text()) == table.to_dict()


def test_label_problem_rejects_foreign_values_speckle_and_floods(table):
    from nerfdyn_sim.cameras import RigConfig
    from nerfdyn_sim.cell import CellConfig, PushingCell

    n = len(table.entries)
    cell = PushingCell(CellConfig(), RigConfig(width=64, height=64))
    try:
        cell.reset(3, 4)
        real = Masker(table).labels(cell.render())
    finally:
        cell.close()
    assert all(label_problem(v, table) is None for v in real)          # mask_node's own labels pass
    assert label_problem(np.zeros((48, 64), np.uint8), table) is None   # nothing seen: for the encoder to say
    rng = np.random.default_rng(0)
    reason, text = label_problem(rng.integers(0, 256, (64, 64), dtype=np.uint8), table)
    assert reason == LABEL_VALUES and f'labels 1..{n}' in text
    speckle = np.where(rng.random((64, 64)) < 0.2, rng.integers(1, n + 1, (64, 64)), 0).astype(np.uint8)
    reason, text = label_problem(speckle, table)
    assert reason == LABEL_SCATTER and 'touch their own label' in text
    reason, text = label_problem(rng.integers(0, n + 1, (64, 64), dtype=np.uint8), table)
    assert reason == LABEL_SCATTER and 'of the image labelled' in text
