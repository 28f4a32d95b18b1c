import json

from descpp.cli import main


def test_info_json(capsys):
    assert main(["info", "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["presets"]["orb"]["params"]["mamba-afts"] == 2_442_212
    assert set(info["presets"]) == {"orb", "sift", "superpoint", "alike"}
    assert "reference" in info["scan_backends"] and "torch" in info["scan_backends"]
    assert "version" in info
