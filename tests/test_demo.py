"""The cavity demo runs, matches Ghia's table and writes a valid PNG."""
import zlib

from stonejax.cli import main


def test_demo_writes_png_and_is_accurate(tmp_path, capsys):
    main(["demo", "cavity", "--out", str(tmp_path), "--n", "32"])
    out = capsys.readouterr().out
    dev = float(out.split("max |u - Ghia| on the centrelines = ")[1].split()[0])
    assert dev < 0.03  # 32^2 at t = 12; 128^2 reaches 0.015 (tests/validation)
    data = (tmp_path / "cavity_re100.png").read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    assert zlib.crc32(data[12:29]) & 0xFFFFFFFF == int.from_bytes(data[29:33], "big")  # IHDR CRC
