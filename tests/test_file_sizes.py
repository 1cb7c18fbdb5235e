"""One job per file: no module of the package is over :data:`MAX_LINES` lines."""

from pathlib import Path

PACKAGE = Path(__file__).resolve().parent.parent / "smppi_gym"
MAX_LINES = 600


def too_long(root: Path, limit: int) -> dict[str, int]:
    """The ``.py`` files below ``root`` with more than ``limit`` lines: path (relative to
    ``root``) -> line count."""
    counts = {
        str(path.relative_to(root)): len(path.read_text().splitlines())
        for path in sorted(root.rglob("*.py"))
    }
    return {name: n for name, n in counts.items() if n > limit}


def test_no_module_is_over_600_lines():
    assert too_long(PACKAGE, MAX_LINES) == {}


def test_too_long_names_each_file_over_the_limit(tmp_path):
    (tmp_path / "sub").mkdir()
    (tmp_path / "short.py").write_text("x = 1\n" * 3)
    (tmp_path / "sub" / "long.py").write_text("x = 1\n" * 4)
    (tmp_path / "notes.txt").write_text("x\n" * 10)
    assert too_long(tmp_path, 3) == {str(Path("sub") / "long.py"): 4}
