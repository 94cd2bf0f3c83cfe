"""The `perceived` parser and its localiser maps: fitted on a dataset the project collects, refused for another
encoder, and a parse that depends on the image alone, never on the env's object list."""
from __future__ import annotations

import json

import numpy as np
import pytest

from pivot_r.encoders import make_image_encoder
from pivot_r.encoders.frames import OBJECTS
from pivot_r.inputs import maps
from pivot_r.vlm import make_parser, observe


@pytest.fixture(scope="module")
def fitted(small_dataset, tmp_path_factory):
    encoder = make_image_encoder("simclip:random")
    out = tmp_path_factory.mktemp("maps") / "random.maps.json"
    assert maps.main(["--dataset", str(small_dataset), "--encoder", "simclip:random", "--out", str(out)]) == 0
    return out, encoder


def test_maps_are_fitted_and_read_back_for_their_encoder(fitted):
    path, encoder = fitted
    blob = json.loads(path.read_text())
    assert blob["encoder"] == {"name": "simclip:random", "checkpoint": "random:0"}
    assert blob["report"]["train_demos"] >= 1 and "command" in blob
    coef = maps.load(path, encoder)
    assert coef.shape == (len(OBJECTS), 6, 3) and np.isfinite(coef).all()


def test_maps_of_another_encoder_or_a_damaged_file_are_refused(fitted, tmp_path):
    path, _ = fitted
    with pytest.raises(maps.MapsError, match="fitted for the encoder 'random:0'"):
        maps.load(path, make_image_encoder("simclip:random:1"))
    bad = tmp_path / "bad.maps.json"
    blob = json.loads(path.read_text())
    blob["coef"] = blob["coef"][:-1]
    bad.write_text(json.dumps(blob))
    with pytest.raises(maps.MapsError, match="coef must be"):
        maps.load(bad, make_image_encoder("simclip:random"))
    bad.write_text("{")
    with pytest.raises(maps.MapsError, match="cannot be read"):
        maps.load(bad, make_image_encoder("simclip:random"))
    with pytest.raises(maps.MapsError, match="python -m pivot_r.inputs.maps"):
        maps.load(tmp_path / "missing.json", make_image_encoder("simclip:random"))


def test_the_parse_comes_from_the_image_not_the_env_object_list(fitted, env):
    path, _ = fitted
    # in_view=0 lists every catalogue object, so the untrained encoder's grammar has something to ground on
    parser = make_parser("perceived", encoder="simclip:random", maps=str(path), in_view=0.0)
    assert not parser.privileged
    obs, info = env.reset(seed=5, options={"level": 1, "skill": "pick"})
    seen = parser.see(obs["rgb"])
    assert [o["name"] for o in seen] == list(OBJECTS)
    assert all(len(o["position"]) == 3 and np.isfinite(o["position"]).all() for o in seen)
    answers = []
    for objects in (info["objects"], [], [{"name": "decoy", "position": [9.0, 9.0, 9.0]}]):
        parser.reset()
        o = observe(parser, obs, dict(info, objects=objects))
        answers.append(parser(o))
    assert not parser.received_info
    assert len({(a.primitive, a.task, a.note) for a in answers}) == 1, answers
    with pytest.raises(ValueError, match="needs the policy camera's image"):
        parser.see(None)
