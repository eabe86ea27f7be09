"""What setup.cfg cannot say: install rl-zoo3's start-up hook (sb3_dsr_zoo.pth) and ship hyperparams/*.yml.

Regular installs (wheels): build_py puts sb3_dsr_zoo.pth at the root of site-packages and copies
hyperparams/*.yml into the package as sb3_dsr/hyperparams/. Editable installs (pip install -e .): the
editable wheel gets the same .pth, and sb3_dsr reads the YAML from the checkout's hyperparams/.
"""

import glob
import os

from setuptools import setup
from setuptools.command.build_py import build_py
from setuptools.command.editable_wheel import editable_wheel

PTH = "sb3_dsr_zoo.pth"


class BuildPyWithZooHook(build_py):
    def run(self):
        super().run()
        if self.editable_mode:
            return
        self.copy_file(PTH, os.path.join(self.build_lib, PTH), preserve_mode=False)
        target = os.path.join(self.build_lib, "sb3_dsr", "hyperparams")
        self.mkpath(target)
        for path in sorted(glob.glob(os.path.join("hyperparams", "*.yml"))):
            self.copy_file(path, os.path.join(target, os.path.basename(path)), preserve_mode=False)


class _StrategyWithZooHook:
    """Wraps setuptools' editable strategy so that the editable wheel also holds sb3_dsr_zoo.pth."""

    def __init__(self, strategy):
        self.strategy = strategy

    def __call__(self, wheel, files, mapping):
        self.strategy(wheel, files, mapping)
        with open(PTH, "rb") as file:
            wheel.writestr(PTH, file.read())

    def __enter__(self):
        self.strategy.__enter__()
        return self

    def __exit__(self, *exc_info):
        return self.strategy.__exit__(*exc_info)


class EditableWheelWithZooHook(editable_wheel):
    def _select_strategy(self, *args, **kwargs):
        return _StrategyWithZooHook(super()._select_strategy(*args, **kwargs))


setup(cmdclass={"build_py": BuildPyWithZooHook, "editable_wheel": EditableWheelWithZooHook})
