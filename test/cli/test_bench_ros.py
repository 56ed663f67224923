"""`poem bench ros` at a small size: nothing lost, every state answered."""

from __future__ import annotations

import json

from poem_ros.cli.main import main


def test_bench_ros_counts_every_message(tmp_path, capsys):
    rc = main(['bench', 'ros', '--rate', '200', '--duration', '1', '--latency-states', '30', '--json',
               '--out', str(tmp_path)])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    rec = out['recorder']
    assert rec['published'] == 600 and rec['recorded'] == 600 and rec['lost_total'] == 0
    assert rec['recorder_exit'] == 0
    server = out['policy_server']
    assert server['answered'] == 30 and server['round_trip_us']['p50'] > 0
    assert server['server_inference_us']['p50_us'] > 0
