"""hsv_tool on image files and bags."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from nerfdyn_common import messages as m
from nerfdyn_common.bag import BagWriter
from nerfdyn_perception import hsv_tool
from nerfdyn_sim.palette import OBJECT_COLORS, PUSHER_COLOR


def _image() -> np.ndarray:
    rgb = np.full((30, 40, 3), 153, np.uint8)
    rgb[5:15, 5:15] = np.round(np.array(PUSHER_COLOR.rgb) * 255)          # red: hue wraps around 0
    rgb[5:10, 10:15] = np.round(np.array(PUSHER_COLOR.rgb) * 180)
    rgb[18:28, 20:35] = np.round(np.array(OBJECT_COLORS[5].rgb) * 255)    # azure
    rgb[2:4, 37:39] = (204, 61, 0)      # saturated, but its hue (9 = 18 deg) is in the red-orange gap
    return rgb


def _run(capsys, *argv) -> tuple[int, str, str]:
    rc = hsv_tool.main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


def test_table_masks_report(tmp_path, capsys):
    path = tmp_path / 'frame.png'
    cv2.imwrite(str(path), cv2.cvtColor(_image(), cv2.COLOR_RGB2BGR))
    rc, out, _ = _run(capsys, str(path), '--json', '--save-labels', str(tmp_path / 'labels.png'))
    assert rc == 0
    report = json.loads(out)
    entries = {e['name']: e for e in report['entries']}
    red, azure = entries['red'], entries['azure']
    assert red['label'] == 1 and red['pixels'] == 100    # 40x30: the 'auto' median is off
    assert azure['pixels'] == 150
    assert red['h']['mean'] == pytest.approx(0.0, abs=0.6) or red['h']['mean'] == pytest.approx(180.0, abs=0.6)
    assert red['s']['min'] >= 225 and red['v']['min'] < red['v']['max']
    lo, hi = red['suggested']['h']
    assert lo > hi       # suggests a wrapping range for red
    assert azure['h']['mean'] == pytest.approx(OBJECT_COLORS[5].opencv_hue, abs=0.6)
    assert entries['lime']['pixels'] == 0
    assert report['unclaimed_saturated']['pixels'] == 4
    assert report['unclaimed_saturated']['h']['mean'] == pytest.approx(9.0, abs=0.6)
    saved = cv2.imread(str(tmp_path / 'labels.png'))
    assert saved.shape == (30, 40, 3) and saved[20, 25].tolist() != [0, 0, 0]

    rc, text, _ = _run(capsys, str(path))
    assert rc == 0 and 'label   1 red (pusher)' in text and 'suggested range' in text
    rc, out, _ = _run(capsys, str(path), '--json', '--morphology-kernel', '3')
    entries = {e['name']: e for e in json.loads(out)['entries']}
    assert entries['red']['pixels'] == 96 and entries['azure']['pixels'] == 146    # corners rounded off


def test_roi_report_and_errors(tmp_path, capsys):
    path = tmp_path / 'frame.png'
    cv2.imwrite(str(path), cv2.cvtColor(_image(), cv2.COLOR_RGB2BGR))
    rc, out, _ = _run(capsys, str(path), '--roi', '20,18,15,10', '--json')
    roi = json.loads(out)['roi']
    assert rc == 0 and roi['pixels'] == 150 and roi['s']['p50'] == pytest.approx(230, abs=2)
    rc, _, err = _run(capsys, str(path), '--roi', '30,20,20,20')
    assert rc == 1 and 'outside the 40x30 image' in err
    rc, _, err = _run(capsys, str(path), '--roi', '1,2,3')
    assert rc == 1 and 'x,y,w,h' in err
    rc, _, err = _run(capsys, str(tmp_path / 'missing.png'))
    assert rc == 1 and 'cannot read' in err
    with pytest.raises(SystemExit):
        hsv_tool.main([])


def test_reads_an_image_from_a_bag(tmp_path, capsys):
    rgb = _image()
    bag = tmp_path / 'bag'
    topic = '/cam2/image_raw'
    with BagWriter(bag, [m.TopicSpec(topic, m.IMAGE, m.SENSOR)]) as w:
        for i in range(3):
            frame = rgb if i == 2 else np.zeros_like(rgb)
            w.write(topic, 1000 + i, m.serialize(m.image_msg(frame, 1000 + i, 'cam2')))
    rc, out, err = _run(capsys, '--bag', str(bag), '--topic', topic, '--index', '-1', '--json')
    assert rc == 0, err
    report = json.loads(out)
    assert report['source'].endswith('[2/3]')
    assert {e['name']: e['pixels'] for e in report['entries']}['azure'] == 150
    rc, _, err = _run(capsys, '--bag', str(bag), '--topic', '/nope')
    assert rc == 1 and "no topic '/nope'" in err and topic in err
    rc, _, err = _run(capsys, '--bag', str(bag), '--topic', topic, '--index', '3')
    assert rc == 1 and 'out of range' in err
