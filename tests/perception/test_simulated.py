"""The simulated sensor model: quality terms, determinism, and confusions that follow text similarity."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.messages import GroundTruthObject
from services.perception.simulated import SimulatedSensor, sensor_quality, view_geometry


def test_sensor_quality_terms() -> None:
    big = 1e9
    assert sensor_quality(visible_fraction=0.75, area_px=big, view_angle_rad=0.0, flatness=1.0) == pytest.approx(1.0)
    # half of V_FULL visible, area = A_REF: 0.5 * (1 - e^-1)
    assert sensor_quality(visible_fraction=0.375, area_px=800, view_angle_rad=0.0, flatness=0.0) == pytest.approx(
        0.5 * (1 - math.exp(-1)))
    # a flat object seen edge-on keeps 1 - 0.7 of its quality; a round one (flatness 0) keeps all
    assert sensor_quality(visible_fraction=1.0, area_px=big, view_angle_rad=math.pi / 2, flatness=1.0) == (
        pytest.approx(0.3))
    assert sensor_quality(visible_fraction=1.0, area_px=big, view_angle_rad=math.pi / 2, flatness=0.0) == (
        pytest.approx(1.0))
    assert sensor_quality(visible_fraction=0.0, area_px=big, view_angle_rad=0.0, flatness=0.0) == 0.0


def test_view_geometry_of_a_flat_box() -> None:
    # thin along x (0.1) and wide along y (0.4): the wide face's normal is x
    obj = GroundTruthObject(object_id=1, label="cereal box", box_min=np.array([1.9, -0.2, 0.4]),
                            box_max=np.array([2.0, 0.2, 0.7]))
    T = np.eye(4)
    theta, flat = view_geometry(obj, T)  # camera at the origin, looking along +x at the wide face
    assert flat == pytest.approx(0.75)
    assert theta == pytest.approx(0.0, abs=1e-6)
    T[:3, 3] = [1.95, -2.0, 0.5]  # from the side: edge-on
    theta, _ = view_geometry(obj, T)
    assert theta == pytest.approx(math.pi / 2, abs=1e-6)


@pytest.fixture(scope="module")
def sensor(encoder) -> SimulatedSensor:  # type: ignore[no-untyped-def]
    return SimulatedSensor(encoder=encoder, seed=7, errors="independent")


LABELS = ["mug", "cup", "clock", "stapler", "cereal box"]


def test_perfect_quality_is_not_the_bare_label_embedding(sensor: SimulatedSensor) -> None:
    """s = 1: alpha = 1, g_s = 1, so f = normalize(e_true + ETA_0 xi) with |xi| ~ 1 nearly orthogonal to e_true
    (D = 384): cos(f, e_true) ~ 1 / sqrt(1 + ETA_0^2) = 1 / sqrt(1 + 2.5^2) = 0.371, and the true label wins."""
    emb = sensor.embed_text(LABELS)
    fs = [sensor.evidence(true_label="mug", labels=LABELS, label_emb=emb, quality=1.0, frame_id=fid, object_id=3)
          for fid in range(200)]
    cos_true = np.array([float(f @ emb[0]) for f in fs])
    assert cos_true.mean() == pytest.approx(1.0 / np.sqrt(1.0 + 2.5**2), abs=0.02)
    assert sum(int(np.argmax(emb @ f)) == 0 for f in fs) >= 190


def test_calibrated_tau_gives_confident_but_not_certain_clear_views(sensor: SimulatedSensor) -> None:
    """With the backend's calibrated tau a clear view (s = 1) is confident, q(true) in (0.6, 0.99), and a poor
    view (s = 0.05) is close to flat (max q < 0.6) -- the paper needs several views per object."""
    from services.perception.backends import DEFAULT_TAU
    from services.perception.core import in_frame_belief

    emb = sensor.embed_text(LABELS)
    tau = DEFAULT_TAU["simulated"]

    def mean_q(quality: float) -> np.ndarray:
        return np.mean([in_frame_belief(sensor.evidence(true_label="mug", labels=LABELS, label_emb=emb,
                                                         quality=quality, frame_id=fid, object_id=4), emb, tau)[0]
                        for fid in range(200)], axis=0)

    clear, poor = mean_q(1.0), mean_q(0.05)
    assert 0.6 < clear[0] < 0.99
    assert poor.max() < 0.6 and poor[0] < clear[0]


def test_evidence_is_seeded(sensor: SimulatedSensor, encoder) -> None:  # type: ignore[no-untyped-def]
    emb = sensor.embed_text(LABELS)
    kw = dict(true_label="mug", labels=LABELS, label_emb=emb, quality=0.3, object_id=3)
    a = sensor.evidence(frame_id=1, **kw)
    assert np.array_equal(a, sensor.evidence(frame_id=1, **kw))
    assert not np.allclose(a, sensor.evidence(frame_id=2, **kw))
    other = SimulatedSensor(encoder=encoder, seed=8, errors="independent")
    assert not np.allclose(a, other.evidence(frame_id=1, **kw))


def test_low_quality_confuses_text_similar_labels(sensor: SimulatedSensor) -> None:
    emb = sensor.embed_text(LABELS)
    wins = {lab: 0 for lab in LABELS}
    for fid in range(300):
        f = sensor.evidence(true_label="mug", labels=LABELS, label_emb=emb, quality=0.4, frame_id=fid, object_id=1)
        wins[LABELS[int(np.argmax(emb @ f))]] += 1
    wrong = {k: v for k, v in wins.items() if k != "mug"}
    assert 0 < sum(wrong.values()) < 250  # evidence is weak but not useless
    assert max(wrong, key=wrong.get) == "cup"  # the text-closest label (cos 0.71) takes most errors
    high = [int(np.argmax(emb @ sensor.evidence(true_label="mug", labels=LABELS, label_emb=emb, quality=0.9,
                                                frame_id=fid, object_id=1))) for fid in range(100)]
    assert high.count(0) >= 90


def test_weaker_evidence_is_flatter(sensor: SimulatedSensor) -> None:
    emb = sensor.embed_text(LABELS)
    cos_hi = np.mean([float(emb[0] @ sensor.evidence(true_label="mug", labels=LABELS, label_emb=emb, quality=0.95,
                                                     frame_id=f, object_id=2)) for f in range(50)])
    cos_lo = np.mean([float(emb[0] @ sensor.evidence(true_label="mug", labels=LABELS, label_emb=emb, quality=0.2,
                                                     frame_id=f, object_id=2)) for f in range(50)])
    # s = 0.95: g_s (alpha ~ 1) against noise ETA_0 + ETA 0.05 = 2.65 -> cos ~ 0.35; s = 0.2: 0.28 vs 4.9 -> < 0.15
    assert cos_hi > 0.3 > 0.15 > cos_lo


def _labels_seen(sensor: SimulatedSensor, *, object_id: int, cells: list[tuple[int, int]], frames: int,
                 quality: float) -> list[int]:
    emb = sensor.embed_text(LABELS)
    out = []
    for fid in range(frames):
        cell = cells[fid % len(cells)]
        f = sensor.correlated_evidence(true_label="mug", labels=LABELS, label_emb=emb, quality=quality,
                                       frame_id=fid, object_id=object_id, cell=cell)
        out.append(int(np.argmax(emb @ f)))
    return out


def _agreement(sensor: SimulatedSensor) -> float:
    """Mean share of twelve views of one viewpoint cell that name the cell's most frequent label (40 objects)."""
    shares = []
    for oid in range(40):
        seen = _labels_seen(sensor, object_id=oid, cells=[(3, 0)], frames=12, quality=0.3)
        shares.append(max(seen.count(c) for c in set(seen)) / len(seen))
    return float(np.mean(shares))


def test_correlated_errors_repeat_from_one_viewpoint(encoder) -> None:  # type: ignore[no-untyped-def]
    # 1.0 with the fitted RHO = 1 (a cell's views share their randomness); 0.61 with the correlation turned off
    # (0.56 at the former noise floor ETA_0 = 0.5: less noise, more chance agreement)
    corr = _agreement(SimulatedSensor(encoder=encoder, seed=7, errors="correlated"))
    uncorr = _agreement(SimulatedSensor(encoder=encoder, seed=7, errors="correlated", rho=0.0, persist=0.0))
    assert corr > 0.9 and uncorr < 0.7
    with pytest.raises(ValueError, match="errors"):
        SimulatedSensor(encoder=encoder, errors="sometimes")
