"""``documentation/index.html`` of each FMU: generated, complete for an importing user."""

from __future__ import annotations

import html
import zipfile
from html.parser import HTMLParser
from pathlib import Path

import pytest

from fmus.packaging import documentation
from fmus.packaging.build import build_all
from fmus.spec import SPECS

VOID = {"meta", "br", "hr", "img", "input", "link"}


class _Balance(HTMLParser):
    """Records unbalanced tags (the pages are hand-assembled strings)."""

    def __init__(self) -> None:
        super().__init__()
        self.stack: list[str] = []
        self.problems: list[str] = []
        self.ids: set[str] = set()

    def handle_starttag(self, tag, attrs):
        self.ids.update(v for k, v in attrs if k == "id")
        if tag not in VOID:
            self.stack.append(tag)

    def handle_endtag(self, tag):
        if not self.stack or self.stack[-1] != tag:
            self.problems.append(f"</{tag}> closes <{self.stack[-1] if self.stack else None}>")
        else:
            self.stack.pop()


@pytest.mark.parametrize("name", list(SPECS))
def test_page_is_well_formed_and_complete(name: str) -> None:
    spec = SPECS[name]
    page = documentation.render(spec)
    parser = _Balance()
    parser.feed(page)
    assert parser.problems == [] and parser.stack == [], (parser.problems, parser.stack)
    assert {"use", "equations", "variables", "notes", "source"} <= parser.ids

    assert f"How to use {name}.fmu" in page
    assert "No third-party packages" in page and "LD_PRELOAD" in page and "PYTHONHOME" in page
    assert "physical defaults" in page
    for _module, names in documentation.EQUATIONS[name]:
        for fn in names:
            assert f"<code>{fn}(" in page, fn
    for var in spec.variables:
        assert f"<td>{var.name}</td>" in page, var.name


def test_connections_follow_model_a() -> None:
    """Inputs name their sources (MODEL.md §A); only Model 2's pair has the loop note."""
    pages = {name: documentation.render(spec) for name, spec in SPECS.items()}
    assert "Model 1: StarterMotor1.I; Model 2: StarterMotor2.I" in pages["Battery"]
    assert "<td>Model 1: Battery.U_b</td>" in pages["StarterMotor1"]
    assert "<td>Model 2: Engine2.omega</td>" in pages["StarterMotor2"]
    assert "<td>Model 1: StarterMotor1.T_em</td>" in pages["Engine1"]
    loop = "Algebraic loop"
    assert loop in pages["Battery"] and loop in pages["StarterMotor2"]
    assert all(loop not in pages[n] for n in ("StarterMotor1", "Engine1", "Engine2"))
    assert "Battery.U_b → StarterMotor2.U_b → StarterMotor2.I → Battery.I" in pages["Battery"]


def test_loop_gain_from_the_physics() -> None:
    # R_0/R_em = 0.006·(1 + 0.5·0.1)/0.008 at SOC 0.9, 0.006/0.008 at full charge.
    assert documentation.loop_gain_model2() == pytest.approx(0.7875)
    assert documentation.loop_gain_model2(1.0) == pytest.approx(0.75)


def test_engine_friction_transcription() -> None:
    from fmus.physics import engine

    text = documentation._readable_body(engine.EngineTerms)
    assert "L_r = K_1·(K_2 + Dp)  # (3.30)" in text
    assert "T_f2 += C_3·mu·w·H_k·H_k  # (3.32)" in text
    assert "T_p = T_p" not in text  # attribute copies are left out
    assert html.escape(text) in documentation.render(SPECS["Engine2"])


class _Rows(HTMLParser):
    """The rows of the page's variables table (the one whose header starts with "name")."""

    def __init__(self) -> None:
        super().__init__()
        self.tables: list[list[list[str]]] = []
        self._cell: list[str] | None = None

    def handle_starttag(self, tag, attrs):
        if tag == "table":
            self.tables.append([])
        elif tag == "tr" and self.tables:
            self.tables[-1].append([])
        elif tag in ("td", "th"):
            self._cell = []

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self._cell is not None:
            self.tables[-1][-1].append("".join(self._cell))
            self._cell = None

    def handle_data(self, data):
        if self._cell is not None:
            self._cell.append(data)


def test_built_fmu_page_agrees_with_its_model_description(tmp_path: Path) -> None:
    """The page inside the built FMU against the FMU's own modelDescription.xml (read by
    fmpy), not against the function that rendered it: every variable with its causality,
    unit, bounds and default value."""
    from fmpy import read_model_description

    (fmu,) = build_all(tmp_path, ["StarterMotor2"])
    with zipfile.ZipFile(fmu) as z:
        page = z.read("documentation/index.html").decode("utf-8")
    parser = _Rows()
    parser.feed(page)
    table = next(t for t in parser.tables if t and t[0][:2] == ["name", "causality"])
    head, rows = table[0], {r[0]: dict(zip(table[0], r, strict=True)) for r in table[1:]}
    assert head[3:7] == ["unit", "min", "max", "default"]
    md = read_model_description(str(fmu))
    units = {t.name: t.unit for t in md.typeDefinitions}
    assert set(rows) == {v.name for v in md.modelVariables}
    for v in md.modelVariables:
        row = rows[v.name]
        assert row["causality"] == v.causality, v.name
        assert row["unit"] == (
            v.unit or units.get(v.declaredType.name if v.declaredType else "") or ""
        ), v.name
        if v.min is not None:
            assert float(row["min"].split()[-1]) == pytest.approx(float(v.min)), v.name
        if v.max is not None:
            assert float(row["max"].split()[-1]) == pytest.approx(float(v.max)), v.name
        if v.causality == "parameter" and v.type == "Real":
            assert float(row["default"]) == pytest.approx(float(v.start), rel=1e-12), v.name
