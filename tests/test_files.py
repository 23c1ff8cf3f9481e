import json

import numpy as np
import pytest

from lerobot_awm.utils.files import write_json_atomically


def test_reports_are_replaced_whole_and_a_failed_write_keeps_the_old_one(tmp_path):
    path = tmp_path / "reports" / "metrics.json"
    write_json_atomically(path, {"success_rate": 0.5})
    write_json_atomically(path, {"success_rate": 0.7})
    assert json.loads(path.read_text()) == {"success_rate": 0.7}

    with pytest.raises(TypeError):
        write_json_atomically(path, {"success_rate": object()})  # not JSON: fails before anything is written
    assert json.loads(path.read_text()) == {"success_rate": 0.7}
    assert sorted(p.name for p in path.parent.iterdir()) == ["metrics.json"]


def test_images_are_written_whole_as_a_picture_or_an_animation(tmp_path):
    from PIL import Image

    from lerobot_awm.tools.explain import save_pictures

    panels = [np.full((40 + i, 30, 3), 60 * i, dtype=np.uint8) for i in range(5)]  # heights differ
    save_pictures(panels, tmp_path / "rationale_000")
    with Image.open(tmp_path / "rationale_000.png") as sheet:
        assert sheet.size == (4 * 30, 44)  # the first four chunks side by side, padded to one height
    with Image.open(tmp_path / "rationale_000.gif") as animation:
        assert animation.n_frames == 5 and animation.size == (30, 44)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rationale_000.gif", "rationale_000.png"]
