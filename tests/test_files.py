import json

import pytest

from lerobot_awm.files import write_json_atomically


def test_reports_are_replaced_whole_and_a_failed_write_keeps_the_old_one(tmp_path):
    path = tmp_path / "reports" / "metrics.json"
    write_json_atomically(path, {"success_rate": 0.5})
    write_json_atomically(path, {"success_rate": 0.7})
    assert json.loads(path.read_text()) == {"success_rate": 0.7}

    with pytest.raises(TypeError):
        write_json_atomically(path, {"success_rate": object()})  # not JSON: fails before anything is written
    assert json.loads(path.read_text()) == {"success_rate": 0.7}
    assert sorted(p.name for p in path.parent.iterdir()) == ["metrics.json"]
