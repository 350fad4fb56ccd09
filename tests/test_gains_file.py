"""``spec.config.gains_to_toml``: the gains file that ``load_gains`` reads back exactly."""

from __future__ import annotations

import tomllib

import pytest

from amv_codegen.spec.config import ClikGains, Gains, JointGains, XYGains, YawGains, gains_to_toml, load_gains


@pytest.mark.parametrize("gains", [
    Gains(),
    Gains(yaw=YawGains(kp=-3.0000000000000004, ki=1e-300, kd=0.1 + 0.2),
          xy=XYGains(kp=(12.5, -12.5), ki=(1 / 3, 2 / 3), kd=(7.0, 7.25), kdd=(1e-3, 5.0)),
          joint=JointGains(kp=(1.0, 2.0, 3.0), kp1=50.0, kd=(0.1, 0.2, 0.3)),
          clik=ClikGains(k=(1.0, 2.0, 3.0, 4.0, 5.0, 6.0))),
    Gains(joint=JointGains(kp=(), kp1=(), kd=())),  # a vehicle without arm joints
], ids=["published", "every-kind-of-value", "no-joints"])
def test_load_gains_reads_back_exactly_what_gains_to_toml_writes(gains, tmp_path):
    f = tmp_path / "g.toml"
    f.write_text(gains_to_toml(gains))
    back = load_gains(f)
    assert back == gains
    assert back.as_dict() == gains.as_dict()  # also the kinds: a common per-joint value stays a number
    assert gains_to_toml(back) == gains_to_toml(gains)


def test_comment_lines_and_layout(tmp_path):
    text = gains_to_toml(Gains(), comment="tuned by amv-tune\nsecond line")
    assert text.startswith("# tuned by amv-tune\n# second line\n[gains.roll_pitch]\n")
    data = tomllib.loads(text)
    assert set(data) == {"gains"} and list(data["gains"]) == list(Gains().as_dict())
    assert data["gains"]["joint"]["kp"] == 1.0 and data["gains"]["xy"]["kp"] == [10.0, -10.0]
    f = tmp_path / "g.toml"
    f.write_text(text)
    assert load_gains(f, base=Gains(yaw=YawGains(kp=5.0))) == Gains()  # the file sets every gain
