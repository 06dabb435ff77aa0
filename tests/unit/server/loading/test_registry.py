"""The face registry: a face whose load or warm-up fails is failed (not loading for ever), and
its error never shows the upload folder."""

from __future__ import annotations

import pytest

from server.errors import MeshError


def test_a_face_whose_warm_up_fails_is_failed_not_loading_forever() -> None:
    # The warm-up (first deforms: compiled kernels) ran outside the error handling: a face
    # that failed there stayed "loading" for ever and its id could never be retried.
    from server.loading.registry import FaceRegistry

    class Broken:
        vertex_count = 3

        def deform_into(self, frame: object, out: object) -> object:
            raise MemoryError

    registry = FaceRegistry()
    entry = registry.reserve("broken", "upload")
    entry.hide = "/srv/facecast/uploads/broken"
    with pytest.raises(MemoryError):
        registry.load_now(entry, lambda progress: Broken())  # type: ignore[arg-type,return-value]
    assert entry.state == "failed"
    assert entry.error == "MemoryError"
    assert registry.ready_face("broken") is None


def test_load_errors_hide_the_upload_folder() -> None:
    from server.loading.registry import FaceRegistry

    def fails(progress: object) -> object:
        raise MeshError("/srv/facecast/uploads/scan/mesh.obj: no triangle geometry found")

    registry = FaceRegistry()
    entry = registry.reserve("scan", "upload")
    entry.hide = "/srv/facecast/uploads/scan"
    with pytest.raises(MeshError):
        registry.load_now(entry, fails)  # type: ignore[arg-type]
    assert entry.error == "mesh.obj: no triangle geometry found"


def test_load_errors_hide_the_upload_folder_even_without_a_file_name() -> None:
    # A glTF buffer URI outside the folder: trimesh names the folder itself ("escapes
    # resolver root /srv/.../scan"), which a prefix with a trailing separator missed.
    from server.errors import MeshError
    from server.loading.registry import FaceRegistry

    def fails(progress: object) -> object:
        raise MeshError(
            "/srv/facecast/uploads/scan/mesh.gltf: not readable ('../x' escapes resolver root "
            "'/srv/facecast/uploads/scan')"
        )

    registry = FaceRegistry()
    entry = registry.reserve("scan", "upload")
    entry.hide = "/srv/facecast/uploads/scan"
    with pytest.raises(MeshError):
        registry.load_now(entry, fails)  # type: ignore[arg-type]
    assert entry.error is not None
    assert "/srv" not in entry.error
    assert entry.error.startswith("mesh.gltf: ")
    assert "'<upload folder>'" in entry.error


def test_an_unknown_face_id_lists_the_ids_that_exist_and_how_ids_are_formed() -> None:
    from server.loading.registry import FaceRegistry

    registry = FaceRegistry()
    registry.reserve("demo", "demo")
    registry.reserve("greta_head", "config")
    said = registry.unknown("greta_head.obj")
    assert said.startswith("no mesh 'greta_head.obj' on this server; its faces: demo, greta_head")
    assert "did you mean 'greta_head'?" in said  # the file name given for its id
    assert "file name without the extension" in said
    assert "did you mean" not in registry.unknown("alice")


def test_an_unknown_face_id_on_a_server_without_faces_says_how_to_add_one() -> None:
    from server.loading.registry import FaceRegistry

    said = FaceRegistry().unknown("demo")
    assert "it has no faces" in said
    assert "--mesh" in said


def test_failed_faces_are_not_offered_and_long_lists_are_cut() -> None:
    from server.loading.registry import FACES_LISTED, FaceRegistry

    registry = FaceRegistry()
    registry.reserve("broken", "upload").state = "failed"
    for i in range(FACES_LISTED + 3):
        registry.reserve(f"face{i:02d}", "upload")
    said = registry.unknown("x")
    assert "broken" not in said
    assert f"face{FACES_LISTED - 1:02d} and 3 more" in said
    assert len(said) < 1024  # within the protocol's error message
