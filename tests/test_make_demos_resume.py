"""launch/make_demos.py refuses to resume a part-written set begun with other content settings
(clean and noise-injected episodes would mix without a word)."""

import dataclasses
import sys
from pathlib import Path

import pytest

from gam_jax.utils.cli import UserError

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "launch"))
import make_demos  # noqa: E402


def test_resume_with_other_noise_is_refused_and_overwrite_starts_again(tmp_path):
    args = make_demos.Args(out=str(tmp_path))
    make_demos.check_resume(tmp_path, args)  # a new set: records its settings
    make_demos.check_resume(tmp_path, args)  # the same again: resumes
    noisy = dataclasses.replace(args, action_noise=0.05, noise_hold=8)
    with pytest.raises(
        UserError, match=r"--action-noise 0.0 \(now 0.05\), --noise-hold 1 \(now 8\)"
    ):
        make_demos.check_resume(tmp_path, noisy)
    with pytest.raises(UserError, match=r"--seed 0 \(now 3\).*--overwrite"):
        make_demos.check_resume(tmp_path, dataclasses.replace(args, seed=3))
    make_demos.check_resume(tmp_path, dataclasses.replace(noisy, overwrite=True))
    make_demos.check_resume(tmp_path, noisy)  # the set now records the noise
    with pytest.raises(UserError, match=r"--action-noise 0.05 \(now 0.0\)"):
        make_demos.check_resume(tmp_path, args)


def test_a_setting_the_record_lacks_is_not_compared(tmp_path):
    # A record of fewer settings (a later make_demos added one): what it has still counts.
    (tmp_path / make_demos.STARTED_FILE).write_text('{"seed": 0}')
    make_demos.check_resume(tmp_path, make_demos.Args(action_noise=0.1))
    with pytest.raises(UserError, match="--action-noise 0.1"):
        make_demos.check_resume(tmp_path, make_demos.Args())


def test_clean_sets_resume_whatever_hold_was_asked(tmp_path):
    make_demos.check_resume(tmp_path, make_demos.Args(noise_hold=8))  # clean: recorded as hold 1
    make_demos.check_resume(tmp_path, make_demos.Args())
