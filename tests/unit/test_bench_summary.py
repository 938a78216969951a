"""``make bench``'s summary: each figure read from its benchmark's JSON, beside its floor from the same run, and a
benchmark that failed shows as missing, not as a number."""

from bench import summary


def test_the_summary_puts_each_figure_beside_its_floor_and_leaves_missing_ones_blank():
    results = {
        "structure": {"speed": {"learn_s_median": 3.0, "floor_s": 12.0, "peak_rss_mb": 410.0}},
        "api": {"latency_ms_p50": 30.0, "decode_ms_median": 10.0},
        "noise": {"failed": 1, "stderr_tail": "boom"},
    }
    rows = {line.split(" | ")[0].lstrip("| "): line for line in summary.table(results).splitlines()[2:]}
    assert rows["learning, N=3000 T=200 (floor: NaN-aware median/MAD)"].endswith("| 3 s | 12 s | 0.25x |")
    assert rows["gateway latency p50 (floor: decoding the PNGs)"].endswith("| 30 ms | 10 ms | 3.00x |")
    assert rows["learning peak RSS"].endswith("| 410 MB | - | - |")
    assert rows["2-DoF arm, 1 mm noise, joint error median (paper: 0.21 deg)"].endswith("| - | - | - |")
    assert len(rows) == len(summary.ROWS)


def test_the_results_file_is_named_by_date_and_machine():
    slug = summary.machine_slug({"cpu": "Intel(R) Xeon(R) Platinum 8375C CPU @ 2.90GHz", "cores": 2})
    assert slug == "2cpu-intel-xeon-platinum-8375c"
