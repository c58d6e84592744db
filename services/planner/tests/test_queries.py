"""The public memory queries (`occ4m.queries`): the table the memory service mounts over HTTP and a
tool-calling model can use; answers, parameter errors and the HTTP status of each failure."""

from __future__ import annotations

import json
import math
from typing import Any

import pytest

from occ4m import queries as q
from occ4m.queries import AmbiguousMemory, MemoryQueryError


def test_every_query_answers(scenes: Any) -> None:
    t1, _ = scenes.t1()
    green = next(o for o in t1.objects if o.label == "green cube")
    got = q.run_query(t1, "last_location", {"phrase": "green cube"})
    assert got == {"query": "last_location", "track_id": green.id, "label": "green cube",
                   "position": list(green.position), "state": green.state}  # fmt: skip
    assert q.run_query(t1, "object", {"phrase": "red block"})["label"] == "red cube"

    t2, want2 = scenes.t2()
    second = q.run_query(t2, "kth_appeared", {"phrase": "marker", "k": "2"})
    assert math.dist(second["position"], want2[3]["target"]["point"]) < 1e-3
    last = q.run_query(t2, "kth_appeared", {"phrase": "green marker", "k": "-1"})
    assert last["track_id"] == second["track_id"]

    t3, want3 = scenes.t3()
    mover = q.run_query(t3, "kth_mover", {"k": "2"})
    assert mover["track_id"] == want3[0]["target"]["track_id"]
    first = q.run_query(t3, "kth_mover", {"k": "1", "phrase": "cube"})
    pose = q.run_query(t3, "pre_motion_pose", {"track_id": first["track_id"]})
    assert math.dist(pose["point"], want3[1]["target"]["point"]) < 1e-3

    t4, want4 = scenes.t4()
    cover = q.run_query(t4, "cover_containing", {"phrase": "red cube"})
    assert cover["track_id"] == want4[0]["target"]["track_id"] and cover["label"] == "grey cover"

    t5, want5 = scenes.t5("magenta", distractor=True)
    tables = json.dumps(scenes.T5_PLACES)
    sign = q.run_query(t5, "last_location", {"phrase": "magenta sign", "on": "table A", "places": tables})
    assert math.dist(sign["position"], want5[3]["target"]["point"]) < 1e-3
    cube = q.run_query(t5, "object", {"phrase": "magenta cube", "on": "table B", "places": tables})
    assert cube["track_id"] == want5[1]["target"]["track_id"]

    t6, want6 = scenes.t6()
    tracks = q.run_query(t6, "recoloured", {"phrase": "red cube"})["tracks"]
    assert [t["track_id"] for t in tracks] == [s["target"]["track_id"] for s in want6[:4:2]]
    assert all(t["label"] == "blue cube" and t["original_id"] != t["track_id"] for t in tracks)


@pytest.mark.parametrize(
    ("name", "params", "status", "match"),
    [
        ("teleport", {}, 400, "unknown query"),
        ("kth_appeared", {"phrase": "marker"}, 400, "needs parameters"),
        ("kth_appeared", {"phrase": "marker", "k": "two"}, 400, "integer"),
        ("object", {"phrase": "cube", "colour": "red"}, 400, "no parameters"),
        ("object", {"phrase": "cube"}, 409, "several equally good"),
        ("object", {"phrase": "yellow cube"}, 404, "no yellow cube"),
        ("kth_mover", {"k": "1"}, 404, "first object to move"),
        ("pre_motion_pose", {"track_id": "obj-0"}, 404, "never moved"),
        ("pre_motion_pose", {"track_id": "obj-404"}, 404, "no track"),
        ("cover_containing", {"phrase": "red cube"}, 404, "no cover contains"),
        ("object", {"phrase": "red cube", "on": "table B"}, 400, "'on' .* needs 'places'"),
        ("object", {"phrase": "red cube", "on": "table B", "places": "{oops"}, 400, "not JSON"),
        ("object", {"phrase": "red cube", "on": "table B", "places": '{"table B": [0, 1]}'}, 400, r"\[x, y, z\]"),
        ("object", {"phrase": "red cube", "on": "table B", "places": '[[0, 0, 0]]'}, 400, "JSON object"),
        ("object", {"phrase": "red cube", "on": "table C", "places": '{"table B": [0, 2, 0]}'}, 404, "no place named"),
        ("object", {"phrase": "red cube", "on": "table B", "places": '{"table A": [0, 0, 0], "table B": [0, 2, 0]}'},
         404, "no red cube on table B"),
    ],
)  # fmt: skip
def test_query_failures_have_statuses(
    scenes: Any, name: str, params: dict[str, str], status: int, match: str
) -> None:
    snapshot, _ = scenes.t1()
    with pytest.raises(MemoryQueryError, match=match) as info:
        q.run_query(snapshot, name, params)
    assert q.http_status(info.value) == status
    assert isinstance(info.value, AmbiguousMemory) == (status == 409)


def test_places_without_on_change_nothing(scenes: Any) -> None:
    t1, _ = scenes.t1()
    plain = q.run_query(t1, "object", {"phrase": "red cube"})
    assert q.run_query(t1, "object", {"phrase": "red cube", "places": '{"table B": [0, 2, 0]}'}) == plain


def test_recoloured_radius_from_the_config(scenes: Any) -> None:
    t6 = scenes.t6_shifted(0.03)  # the blue tracks 3 cm off the originals' last poses
    labels = [t["label"] for t in q.run_query(t6, "recoloured", {"phrase": "red cube"})["tracks"]]
    assert labels == ["blue cube", "blue cube"]  # default QueryConfig: within 5 cm
    tight = q.run_query(t6, "recoloured", {"phrase": "red cube"}, q.QueryConfig(colocated_radius_m=0.02))
    assert [t["label"] for t in tight["tracks"]] == ["red cube", "red cube"]  # no track replaced them


def test_tool_specs_cover_the_table() -> None:
    specs = q.tool_specs()
    assert [s["function"]["name"] for s in specs] == list(q.QUERIES)
    for spec in specs:
        query = q.QUERIES[spec["function"]["name"]]
        params = spec["function"]["parameters"]
        assert set(params["properties"]) == set(query.params)
        assert set(params["required"]) == set(query.params) - set(query.optional)


@pytest.mark.parametrize(
    ("phrase", "label", "match"),
    [
        ("cube", "red cube", True),
        ("red cube", "red cube", True),
        ("red cube", "blue cube", False),
        ("grey cup", "gray cover", True),
        ("red blocks", "red cube", True),
        ("cube", "red marker", False),
    ],
)
def test_phrase_matching(phrase: str, label: str, match: bool) -> None:
    assert q.Phrase.parse(phrase).matches(label) is match
