"""Tables of the documentation generated from the code, so that they cannot drift.

``parameter_rows()`` is the parameter table (``hybrid_inverter.model.params.PARAMETERS``: name,
default, unit, meaning, allowed values), with the per-inverter copies ``L.1`` .. ``L.7``
collapsed into one row ``L.q``.  The directive ``hi-parameter-table`` renders it in a page;
tests/test_docs.py reads the same rows, and .ci/docs_check.py the built page.  Importing this
module needs only the package (Sphinx is imported in ``setup``).
"""

from __future__ import annotations

import re

#: A per-inverter copy of a parameter: ``L.1`` .. ``L.7``.
_PER_INVERTER = re.compile(r"^(?P<base>[A-Za-z_]+)\.(?P<q>[0-9]+)$")


def parameter_table():
    """The code's parameter table and the most inverters (the one place that imports them:
    if the table moves, change this import).

    Returns:
        ``(PARAMETERS, MAX_INVERTERS)``.
    """
    from hybrid_inverter.model.params import MAX_INVERTERS, PARAMETERS

    return PARAMETERS, MAX_INVERTERS


def _number(value: float) -> str:
    """A default as a reader types it: 12 significant digits, no trailing zeros."""
    if float(value).is_integer() and abs(value) < 1e5:
        return str(int(value))
    return re.sub(r"e([+-])0*([0-9])", lambda m: "e" + m[1].replace("+", "") + m[2],
                  f"{value:.12g}")


def default_text(info) -> str:
    """The default of one parameter as the table shows it."""
    if info.choices is not None:
        return info.choices[int(info.default)]
    if info.default is not None:
        return _number(info.default)
    if info.record == "controller":
        return f"the plant's {info.name.removesuffix('_hat')}"
    if info.name == "P_star":
        return "V_m^2 / R of the starting values"
    return "(see its meaning)"


def parameter_rows() -> list[dict[str, str]]:
    """Every parameter once (per-inverter copies as one ``NAME.q`` row), in table order.

    Returns:
        A list of rows, each a dict with the keys ``name``, ``names`` (the parameter names
        the row stands for, comma-separated), ``default``, ``unit``, ``record``,
        ``description`` and ``allowed``.
    """
    PARAMETERS, MAX_INVERTERS = parameter_table()
    rows: list[dict[str, str]] = []
    collapsed: dict[str, dict[str, str]] = {}
    for name, info in PARAMETERS.items():
        match = _PER_INVERTER.match(name)
        if match:
            base = match["base"]
            if base in collapsed:
                collapsed[base]["names"] += f",{name}"
                continue
            if base == "share":
                default = _number(info.default)
            elif base == "P_star":
                default = "its share of V_m^2 / R, or P_star where given"
            else:
                default = f"{base} (the first inverter's)"
            description = re.sub(r"inverter [0-9]+", "inverter q + 1", info.description)
            description = re.sub(r" \(default: [^)]*\)$", "", description)
            row = {"name": f"{base}.q", "names": name, "default": default,
                   "unit": info.unit, "record": info.record,
                   "description": f"{description} (q = 1..{MAX_INVERTERS - 1})",
                   "allowed": info.range_text()}
            collapsed[base] = row
            rows.append(row)
            continue
        rows.append({"name": name, "names": name, "default": default_text(info),
                     "unit": info.unit, "record": info.record,
                     "description": info.description, "allowed": info.range_text()})
    return rows


def toplevel_names() -> list[tuple[str, str]]:
    """The public top-level names of the package (``hybrid_inverter.__all__`` but the
    dunders), each with the module that defines it, as the package is laid out now.

    Returns:
        ``[(name, "module.name"), ...]`` in ``__all__``'s order.
    """
    import importlib

    package = importlib.import_module("hybrid_inverter")
    found = []
    for name in package.__all__:
        if name.startswith("__"):
            continue
        obj = getattr(package, name)
        found.append((name, f"{obj.__module__}.{getattr(obj, '__qualname__', name)}"))
    return found


COLUMNS = (("name", "name"), ("default", "default"), ("unit", "unit"),
           ("record", "part"), ("description", "meaning"), ("allowed", "allowed values"))


def setup(app):
    from docutils import nodes
    from sphinx.util.docutils import SphinxDirective

    class ParameterTable(SphinxDirective):
        """``hi-parameter-table``: the parameter table, from the code."""

        has_content = False

        def run(self):
            table = nodes.table(classes=["hi-parameter-table"])
            group = nodes.tgroup(cols=len(COLUMNS))
            table += group
            for width in (12, 14, 8, 8, 40, 18):
                group += nodes.colspec(colwidth=width)

            def row_of(cells, literal_first):
                row = nodes.row()
                for i, text in enumerate(cells):
                    entry = nodes.entry()
                    para = nodes.paragraph()
                    para += nodes.literal(text, text) if (i == 0 and literal_first) \
                        else nodes.Text(text)
                    entry += para
                    row += entry
                return row

            head = nodes.thead()
            head += row_of([title for _, title in COLUMNS], False)
            group += head
            body = nodes.tbody()
            for r in parameter_rows():
                body += row_of([r[key] for key, _ in COLUMNS], True)
            group += body
            return [table]

    class TopLevelSummary(SphinxDirective):
        """``hi-toplevel-summary``: a summary table of the public top-level names, each
        linked to where its module documents it (found from the objects: no module path is
        written by hand, so the table follows the package's layout)."""

        has_content = False

        def run(self):
            from docutils.statemachine import StringList

            lines = [".. autosummary::", "   :nosignatures:", ""]
            lines += [f"   ~{where}" for _, where in toplevel_names()]
            node = nodes.container()
            self.state.nested_parse(StringList(lines, source="hi-toplevel-summary"),
                                    self.content_offset, node)
            return node.children

    app.add_directive("hi-parameter-table", ParameterTable)
    app.add_directive("hi-toplevel-summary", TopLevelSummary)
    return {"version": "1", "parallel_read_safe": True, "parallel_write_safe": True}
