"""The README's Layout table names every module of the package, and nothing else."""

from pathlib import Path
import re

ROOT = Path(__file__).resolve().parents[1]


def layout_rows():
    """Return the Layout table of README.md: ``{directory: set of module names}``."""
    text = (ROOT / 'README.md').read_text(encoding='utf-8')
    section = text[text.index('## Layout'):]
    rows = {}
    for line in section.splitlines():
        match = re.match(r'\| `(subdive_ros/[a-z_]+/)` \|[^|]*\| (.*) \|$', line)
        if match:
            rows[match[1]] = set(re.findall(r'`([a-z_]+)`', match[2]))
    return rows


def test_the_layout_table_matches_the_tree():
    rows = layout_rows()
    tree = {f'subdive_ros/{path.name}/': {module.stem for module in path.glob('*.py')
                                          if module.stem != '__init__'}
            for path in (ROOT / 'subdive_ros').iterdir()
            if path.is_dir() and (path / '__init__.py').exists()}
    assert rows == tree


def test_the_readme_is_read_in_ten_minutes():
    assert len((ROOT / 'README.md').read_text(encoding='utf-8').splitlines()) <= 400
