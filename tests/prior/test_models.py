"""Model files out of the mediapipe wheel: checked by sha256, one-line errors."""
from __future__ import annotations

import zipfile

import pytest

from heritage3d.core.errors import InputError
from heritage3d.prior.models import MODELS, extract, installed, model_path


def _wheel(path, files: dict[str, bytes]):
    with zipfile.ZipFile(path, "w") as z:
        for name, data in files.items():
            z.writestr(name, data)
    return path


def test_a_wheel_with_other_model_files_is_refused(tmp_path):
    files = {inner: b"not the model" for inner, _ in MODELS.values()}
    wheel = _wheel(tmp_path / "mediapipe-0.10.21-x.whl", {**files, "mediapipe-0.10.21.dist-info/LICENSE": b"L"})
    with pytest.raises(InputError, match="differs from mediapipe==0.10.21's"):
        extract(wheel, tmp_path / "models")
    assert not any((tmp_path / "models").glob("*.tflite"))  # nothing half-written under a final name


def test_a_wheel_without_the_models_is_refused(tmp_path):
    wheel = _wheel(tmp_path / "mediapipe-0.10.30-x.whl", {"mediapipe/__init__.py": b""})
    with pytest.raises(InputError, match="has no mediapipe/modules/"):
        extract(wheel, tmp_path / "models")
    with pytest.raises(InputError, match="not a readable wheel"):
        extract(tmp_path / "missing.whl", tmp_path / "models")


@pytest.mark.skipif(not installed(), reason="pose-prior models not installed (heritage3d install-models)")
def test_installed_models_extract_again_from_their_own_bytes(tmp_path):
    files = {inner: model_path(name).read_bytes() for name, (inner, _) in MODELS.items()}
    wheel = _wheel(tmp_path / "w.whl", {**files, "mediapipe-0.10.21.dist-info/LICENSE": b"Apache-2.0"})
    out = extract(wheel, tmp_path / "models")
    assert sorted(p.name for p in out) == sorted([*MODELS, "LICENSE"])
