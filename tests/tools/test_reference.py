"""docs/reference.md is generated from the specs the nodes declare: it must be up to date."""

from pathlib import Path

import pytest

pytest.importorskip('rclpy')

from flm_tools.reference_docs import render  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]


def test_reference_doc_is_generated_from_the_code():
    committed = (ROOT / 'docs' / 'reference.md').read_text()
    assert committed == render(), (
        'docs/reference.md is stale: run `.venv/bin/python -m flm_tools.reference_docs > docs/reference.md`')


def test_every_declared_parameter_is_documented():
    from flm_core.laws import CONTROLLER_SPECS
    from flm_plant.plant_node import plant_node_specs

    text = (ROOT / 'docs' / 'reference.md').read_text()
    for spec in list(plant_node_specs('paper')) + list(CONTROLLER_SPECS):
        assert f'`{spec.name}`' in text


def test_readme_carries_the_generated_reference():
    from flm_tools.reference_docs import with_readme_section

    readme = (ROOT / 'README.md').read_text()
    assert readme == with_readme_section(readme), (
        'README.md reference section is stale: run `.venv/bin/python -m flm_tools.reference_docs --readme`')
