"""The module paths of 0.1 that moved in 0.2.0 still work, for one release, with a warning."""

from __future__ import annotations

import importlib
import subprocess
import sys

import pytest

from lqr_meta_analysis._deprecated import MOVED

#: A public name of each old module, as a 0.1 user imported it, and where it lives now.
OLD_NAMES = {
    "lqr_meta_analysis.identify": ("identify", "lqr_meta_analysis.sysid.least_squares"),
    "lqr_meta_analysis.estimators": ("estimate_meta_gradient", "lqr_meta_analysis.learning.estimators"),
    "lqr_meta_analysis.learner": ("evaluate_adaptation", "lqr_meta_analysis.learning.evaluate"),
    "lqr_meta_analysis.config": ("TrainConfig", "lqr_meta_analysis.learning.config"),
    "lqr_meta_analysis.run_folder": ("RunFolder", "lqr_meta_analysis.learning.run_folder"),
    "lqr_meta_analysis.simulate": ("RolloutCosts", "lqr_meta_analysis.tasks.protocol"),
    "lqr_meta_analysis.adapters": ("StepFunctionTask", "lqr_meta_analysis.tasks.adapters"),
    "lqr_meta_analysis.adapters.gym": ("GymTask", "lqr_meta_analysis.tasks.adapters.gym"),
    "lqr_meta_analysis.adapters.step": ("StepFunctionTask", "lqr_meta_analysis.tasks.adapters.step"),
    "lqr_meta_analysis.adapters.nonlinear": ("rk4_step", "lqr_meta_analysis.tasks.adapters.nonlinear"),
    "lqr_meta_analysis.adapters.statespace": (
        "statespace_task",
        "lqr_meta_analysis.tasks.adapters.statespace",
    ),
    "lqr_meta_analysis.certcheck": ("check_certificate", "lqr_meta_analysis.certify.standalone"),
    "lqr_meta_analysis.certify.exact": ("prove_common_stabilizer", "lqr_meta_analysis.certify.proof"),
    "lqr_meta_analysis.certify.check": (
        "check_meta_learnability",
        "lqr_meta_analysis.certify.meta_learnability",
    ),
}


def test_every_moved_path_is_tested():
    assert set(OLD_NAMES) == set(MOVED)


@pytest.mark.parametrize("old", sorted(OLD_NAMES))
def test_old_path_imports_with_a_warning_and_gives_the_same_object(old):
    name, new = OLD_NAMES[old]
    sys.modules.pop(old, None)
    with pytest.warns(DeprecationWarning, match=rf"{old} moved in 0\.2\.0 .*{new}"):
        module = importlib.import_module(old)
    assert getattr(module, name) is getattr(importlib.import_module(new), name)
    assert name in module.__all__
    with pytest.raises(AttributeError, match="no attribute 'not_a_name'"):
        module.not_a_name  # noqa: B018


def test_from_import_of_an_old_path_in_a_fresh_interpreter():
    """``from lqr_meta_analysis.learner import train`` as a 0.1 script wrote it."""
    code = (
        "import warnings; warnings.simplefilter('error', DeprecationWarning)\n"
        "try:\n    from lqr_meta_analysis.learner import train\nexcept DeprecationWarning as w:\n"
        "    print('warned:', w)\n"
        "warnings.simplefilter('ignore')\n"
        "from lqr_meta_analysis.learner import train, TrainConfig\n"
        "import lqr_meta_analysis as m\nprint(train is m.train, TrainConfig is m.TrainConfig)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert "warned: lqr_meta_analysis.learner moved in 0.2.0" in out
    assert out.strip().endswith("True True")


def test_renamed_names_warn_and_resolve():
    import lqr_meta_analysis.sweep as sweep
    import lqr_meta_analysis.tasks as tasks

    with pytest.warns(DeprecationWarning, match="use lqr_meta_analysis.tasks.run_rollouts"):
        assert tasks.rollout_costs is tasks.run_rollouts
    with pytest.warns(DeprecationWarning, match="use lqr_meta_analysis.sweep.SweepTask"):
        assert sweep.Task is sweep.SweepTask
    with pytest.raises(AttributeError):
        tasks.not_a_name  # noqa: B018
