from grasp.benchmark import main


def test_benchmark_prints_every_size(capsys):
    assert main(["--repeat", "1"]) == 0
    out = capsys.readouterr().out
    for size in ("224x224", "640x480", "1024x1024"):
        assert f"{size}: make_input" in out
    assert "iou:" in out
