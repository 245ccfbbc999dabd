import numpy as np
import pytest

from quadpf.plot import name_colours, plot_probabilities

PNG = b"\x89PNG\r\n\x1a\n"


def _result(T=60):
    names = ["no_contact", "table", "ball"]
    truth = ["no_contact"] * 20 + ["table"] * 25 + ["ball"] * (T - 45)
    prob = np.full((T, 3), 0.1)
    prob[np.arange(T), [names.index(s) for s in truth]] = 0.8
    prob[30:35] = [0.1, 0.1, 0.8]  # five wrong MAP steps
    return {"names": names, "t": (np.arange(T) * 0.01).tolist(), "prob": prob.tolist()}, truth


@pytest.mark.parametrize("with_labels", [False, True])
def test_plot_writes_png(tmp_path, with_labels):
    result, truth = _result()
    out = plot_probabilities(result, tmp_path / "fig" / "p.png",
                             labels=truth if with_labels else None, title="test")
    assert out == tmp_path / "fig" / "p.png"
    data = out.read_bytes()
    assert data.startswith(PNG) and len(data) > 1000
    assert [p.name for p in out.parent.iterdir()] == ["p.png"]


def test_plot_labels_not_in_names_and_single_step(tmp_path):
    result = {"names": ["no_contact", "x"], "t": [0.0], "prob": [[0.3, 0.7]], "map": ["x"]}
    out = plot_probabilities(result, tmp_path / "p.png", labels=["mystery"])
    assert out.read_bytes().startswith(PNG)


@pytest.mark.parametrize("change,match", [
    (dict(prob=[[0.5, 0.5]] * 60), "shape"),         # rows do not match names
    (dict(names=["no_contact", "table"]), "shape"),
    (dict(t=[0.0, 0.01]), "shape"),
    (dict(names=["a", "a", "b"]), "unique"),
])
def test_plot_rejects_mismatch(tmp_path, change, match):
    result, _ = _result()
    with pytest.raises(ValueError, match=match):
        plot_probabilities(dict(result, **change), tmp_path / "p.png")
    assert not (tmp_path / "p.png").exists()


def test_plot_rejects_wrong_label_count(tmp_path):
    result, truth = _result()
    with pytest.raises(ValueError, match="labels has 59 entries"):
        plot_probabilities(result, tmp_path / "p.png", labels=truth[:-1])


def test_colours_consistent():
    c = name_colours(["no_contact", "table", "ball"])
    assert c["no_contact"] == "#8c8c8c"
    assert len(set(c.values())) == 3
    assert name_colours(["table", "ball", "no_contact"]) == c
