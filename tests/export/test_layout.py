"""The layout's description agrees with the names the archive writer uses."""

from __future__ import annotations

import json

from backend.export import layout


def _matches(name: str) -> list[str]:
    return [e.path for e in layout.FILES if layout.pattern(e).match(name)]


def test_every_name_the_writer_makes_is_exactly_one_documented_file() -> None:
    names = [
        layout.participant_file("P07", "sessions", "tsv"),
        layout.participant_file("P_0.7-x", "tlx", "json"),
        layout.session_file("P07", 3, "session", "json"),
        layout.session_file("P07", 3, "calibration", "json"),
        *(
            layout.session_file("P07", 3, t, e)
            for t in ("runs", "trials", "events", "tlx")
            for e in ("tsv", "json")
        ),
        *(
            layout.stream_file("P07", 3, s, e)
            for s in ("gaze_binocular", "emg", "robot_state", "events", "x1")
            for e in ("csv", "parquet", "json")
        ),
        *(layout.envelope_file("P07", sid, 12, e) for sid in (None, 3) for e in ("csv", "parquet", "json")),
    ]
    for name in names:
        assert len(_matches(name)) == 1, (name, _matches(name))
    assert (
        layout.stream_file("P07", 3, "gaze_3d", "csv") == "sub-P07/ses-3/eyetrack/sub-P07_ses-3_gaze_3d.csv"
    )
    assert layout.stream_file("P07", 3, "new_sensor", "csv").startswith("sub-P07/ses-3/misc/")
    assert (
        layout.envelope_file("P07", None, 12, "csv")
        == "sub-P07/emg/sub-P07_acq-import12_desc-envelope_emg.csv"
    )
    assert layout.root_name(2) == "vergence-study-2" and layout.root_name(2, 9) == "vergence-study-2-ses-9"


def test_the_tree_has_one_line_per_file_and_the_description_is_json() -> None:
    tree = layout.tree().splitlines()
    assert tree[0] == layout.ROOT
    files = [line for line in tree[1:] if not line.strip().split("  ")[0].endswith("/")]
    assert len(files) == len(layout.FILES)
    for line, entry in zip(files, layout.FILES, strict=True):
        assert line.strip().startswith(entry.path.rsplit("/", 1)[-1])
        assert entry.description in line
    described = layout.describe()
    assert json.loads(json.dumps(described)) == described
    assert [f["path"] for f in described["files"]] == [f.path for f in layout.FILES]
    assert set(described["tables"]) == {"participants", "sessions", "runs", "trials", "events", "tlx"}
