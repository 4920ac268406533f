"""The documentation cannot drift from the code (python-control's doc/test_sphinxdocs.py is
the model): what can be checked without building the site or opening a browser.

The built site is checked by .ci/docs_check.py (CI runs it after the docs build with -n -W):
the same tables in the rendered pages, and that a headless Chromium shows them with their
figures.
"""

from __future__ import annotations

import math
import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs" / "source"
README = ROOT / "README.md"
sys.path.insert(0, str(DOCS / "_ext"))

import hi_cli  # noqa: E402  (docs/source/_ext: needs only the package)
import hi_tables  # noqa: E402

import hybrid_inverter  # noqa: E402

PARAMETERS, _ = hi_tables.parameter_table()  # hybrid_inverter.model.params.PARAMETERS

#: The README's first quick-start block, as it must stay (CI runs exactly these commands).
QUICK_START = 'python -m pip install -e ".[test]"\nhybrid-inverter reproduce'
#: Most lines of the README: a front page, the manual lives in docs/source.
README_LINES = 200


def read(path: Path) -> str:
    return path.read_text(encoding="utf-8")


# ---- API reference --------------------------------------------------------------------

def test_the_api_reference_lists_every_public_top_level_name():
    page = read(DOCS / "reference" / "toplevel.md")
    assert "hi-toplevel-summary" in page  # the table generated from __all__
    listed = dict(hi_tables.toplevel_names())
    public = [n for n in hybrid_inverter.__all__ if not n.startswith("__")]
    assert list(listed) == public
    for name, where in listed.items():
        module = where.rsplit(".", 1)[0]
        # defined in a public module of the package: the recursive reference documents it
        assert module.startswith("hybrid_inverter"), (name, where)
        assert not any(part.startswith("_") for part in module.split(".")), (name, where)
        assert where.endswith("." + name), (name, where)


def test_the_api_reference_covers_the_whole_package():
    page = read(DOCS / "reference" / "package.md")
    assert re.search(r"autosummary::\s*\n(\s+:\w+:.*\n)*\s+:recursive:", page)
    assert re.search(r"^\s+hybrid_inverter\s*$", page, flags=re.M)
    conf = read(DOCS / "conf.py")
    for ext in ("sphinx.ext.autodoc", "sphinx.ext.autosummary", "sphinx.ext.napoleon",
                "sphinxarg.ext", "sphinx_gallery.gen_gallery", "myst_parser"):
        assert f'"{ext}"' in conf, ext
    assert "nitpicky = True" in conf


# ---- CLI reference --------------------------------------------------------------------

def test_the_cli_reference_is_generated_from_the_parser_and_names_every_command():
    page = read(DOCS / "reference" / "cli.md")
    assert re.search(r"\.\. argparse::\s*\n\s+:module: hi_cli\s*\n\s+:func: parser", page)
    commands = hi_cli.commands()
    assert commands and "simulate" in commands and "reproduce" in commands
    table = dict(re.findall(r"^\| `([a-z0-9]+)` \| (.+?) \|", page, flags=re.M))
    assert sorted(table) == sorted(commands), "the commands' table of reference/cli.md"
    glance = read(DOCS / "getting_started.md")
    for command in commands:
        assert f"hybrid-inverter {command}" in glance, command


def test_the_cli_reference_shows_the_parsers_own_options():
    from hybrid_inverter.cli import build_parser

    def options(parser):
        found = {tuple(a.option_strings) for a in parser._actions}
        for action in parser._actions:
            if hasattr(action, "choices") and isinstance(action.choices, dict):
                for name, sub in action.choices.items():
                    found |= {(name, *o) for o in options(sub)}
        return found

    assert options(hi_cli.parser()) == options(build_parser())


# ---- parameters -----------------------------------------------------------------------

def test_every_parameter_is_documented_with_its_true_default_and_unit():
    assert "{hi-parameter-table}" in read(DOCS / "reference" / "parameters.md")
    rows = hi_tables.parameter_rows()
    covered = {name: row for row in rows for name in row["names"].split(",")}
    assert sorted(covered) == sorted(PARAMETERS)
    for name, info in PARAMETERS.items():
        row = covered[name]
        assert row["unit"] == info.unit, name
        if info.choices is not None:
            assert row["default"] == info.choices[int(info.default)], name
        elif info.default is not None:
            assert math.isclose(float(row["default"]), info.default, rel_tol=1e-11), name
        else:  # no number: says what it follows
            assert row["default"] and not re.fullmatch(r"[-+0-9.e]+", row["default"]), name


def test_the_hand_written_parameter_summary_gives_the_true_defaults():
    """getting_started.md's ``--set`` table lists defaults by hand: each number is the code's."""
    page = read(DOCS / "getting_started.md")
    checked = 0
    for names, defaults in re.findall(r"^\s*\| ((?:`[A-Za-z0-9_]+`(?:, | or )?)+) \|.*\| (.+?) \|$",
                                      page, flags=re.M):
        names = re.findall(r"`([A-Za-z0-9_]+)`", names)
        values = [v.strip() for v in defaults.split(",")]
        if len(values) != len(names):
            continue
        for name, value in zip(names, values, strict=True):
            if re.fullmatch(r"[-+0-9.e]+", value):
                assert math.isclose(float(value), PARAMETERS[name].default), (name, value)
                checked += 1
    assert checked >= 8  # R, L, C, V_DC, f_s, t_end, v_C0, i_L0 at least


# ---- the README: a front page -------------------------------------------------------

def slug(heading: str) -> str:
    """GitHub's (and MyST's) anchor of a Markdown heading."""
    text = re.sub(r"[^\w\- ]", "", heading.strip().lower().replace("`", ""))
    return text.replace(" ", "-")


def anchors(path: Path) -> set[str]:
    text = re.sub(r"```.*?```", "", read(path), flags=re.S)
    return {slug(h) for h in re.findall(r"^#+ (.+)$", text, flags=re.M)}


def test_the_readme_is_a_front_page():
    text = read(README)
    assert len(text.splitlines()) <= README_LINES
    first = re.search(r"```bash\n(.*?)\n```", text, flags=re.S)
    assert first and first.group(1) == QUICK_START
    assert "python -m pytest" in text
    assert "(docs/fig3.png)" in text
    assert "docs/source" in text and "python -m sphinx" in text  # where the manual is


def test_the_readmes_links_resolve():
    text = re.sub(r"```.*?```", "", read(README), flags=re.S)
    links = re.findall(r"\]\(([^)\s]+)\)", text)
    assert len(links) >= 10
    for link in links:
        if re.match(r"[a-z]+:", link):
            continue  # http(s), mailto: not fetched here
        target, _, anchor = link.partition("#")
        path = (ROOT / target) if target else README
        assert path.exists(), link
        if anchor:
            assert path.suffix == ".md" and anchor in anchors(path), link


@pytest.mark.parametrize("page", sorted(p.relative_to(DOCS).as_posix()
                                        for p in DOCS.rglob("*.md")))
def test_the_docs_pages_figures_exist(page):
    """Every image a page shows is a file (the build checks it too; this is the fast check)."""
    text = read(DOCS / page)
    for target in re.findall(r"!\[[^\]]*\]\(([^)\s]+)\)", text):
        assert (DOCS / page).parent.joinpath(target).resolve().is_file(), (page, target)
