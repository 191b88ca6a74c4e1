"""One campaign task (run_job on one clip) in a plain process and in Dask workers of several setups, taking turns.

Each variant is one process kept running (a plain process reading jobs on stdin, or a
LocalCluster of one worker), warmed up once on the sample pair; the rounds then run the
same job on each in turn, one at a time, and the table gives the medians: wall, the
process's user and system CPU, the task thread's, minor page faults, context switches,
peak RSS, and CPU and wall against the plain process; then each thread's CPU.

Variants (``--variants``, comma-separated): ``plain``; ``dask`` (Dask's defaults) with
``+raw`` (run_job's housekeeping slowdown off), ``+noprof`` (profiler off), ``+slowtick``
(1 s ticks and memory monitor, 5 s system monitor); ``ours`` (ptv.batch.local_cluster),
``ours+notrim`` (and the nanny's MALLOC_TRIM_THRESHOLD_ unset).  Results: the docstring
of bench_batch.py.

Usage: ``python benchmarks/bench_batch_task.py [--rounds 4] [--variants plain,dask+raw,dask,ours]``.
"""
import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import bench_batch  # noqa: E402


def measured(job, raw=False):
    import resource
    import time

    from ptv.batch._task import _run_job, run_job

    th_before = _thread_cpu()
    s0 = resource.getrusage(resource.RUSAGE_SELF)
    th0 = resource.getrusage(resource.RUSAGE_THREAD)
    t0 = time.perf_counter()
    res = (_run_job if raw else run_job)(job)
    wall = time.perf_counter() - t0
    s1 = resource.getrusage(resource.RUSAGE_SELF)
    th1 = resource.getrusage(resource.RUSAGE_THREAD)
    assert res["row"]["status"] == "ok", res["row"]
    threads = _thread_cpu()
    per = {n: threads[n] - th_before.get(n, 0.0) for n in threads}
    return {"threads": per, "wall": wall, "utime": s1.ru_utime - s0.ru_utime, "stime": s1.ru_stime - s0.ru_stime,
            "th_utime": th1.ru_utime - th0.ru_utime, "th_stime": th1.ru_stime - th0.ru_stime,
            "minflt": s1.ru_minflt - s0.ru_minflt, "nivcsw": s1.ru_nivcsw - s0.ru_nivcsw,
            "nvcsw": s1.ru_nvcsw - s0.ru_nvcsw, "maxrss": s1.ru_maxrss / 1024}


def _thread_cpu():
    import os
    out = {}
    tick = os.sysconf("SC_CLK_TCK")
    for tid in os.listdir("/proc/self/task"):
        try:
            stat = open(f"/proc/self/task/{tid}/stat").read()
        except OSError:
            continue
        name = stat[stat.index("(") + 1:stat.rindex(")")]
        f = stat[stat.rindex(")") + 2:].split()
        key = f"{name} main" if tid == str(os.getpid()) else f"{name} {tid}"
        out[key] = (int(f[11]) + int(f[12])) / tick
    return out


SERVER = r"""
import json, sys
sys.path.insert(0, sys.argv[2])
from bench_batch_task import measured
from bench_batch import _warm
_warm(sys.argv[1])
print("ready", flush=True)
for line in sys.stdin:
    print(json.dumps(measured(json.loads(line))), flush=True)
"""


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--variants", default="plain,dask")
    ap.add_argument("--frames", type=int, default=120)
    args = ap.parse_args()
    os.environ["PTV_QUIET"] = "1"
    os.environ["PYTHONPATH"] = str(HERE)
    import dask
    from distributed import Client, LocalCluster

    from ptv.batch import _prepare
    from ptv.batch._inputs import collect

    tmp = Path(tempfile.mkdtemp(prefix="probe."))
    (tmp / "videos").mkdir()
    clips = bench_batch.make_clips(tmp / "videos", 1, args.frames)
    entries, _ = collect(clips)
    options = json.loads(json.dumps({}))
    from ptv.batch import _options
    options = _options({})
    prep = _prepare(entries, tmp / "out", options, True, None, None)
    job = prep[0]["job"]

    runners = {}
    closers = []
    for v in args.variants.split(","):
        if v == "plain":
            p = subprocess.Popen([sys.executable, "-c", SERVER, str(bench_batch.SAMPLE), str(HERE)],
                                 stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
            assert p.stdout.readline().strip() == "ready"

            def run(job, p=p):
                p.stdin.write(json.dumps(job) + "\n")
                p.stdin.flush()
                return json.loads(p.stdout.readline())
            runners[v] = run
            continue
        cfg = {"distributed.scheduler.allowed-failures": 1}
        kw = {}
        raw = "raw" in v.split("+")
        for part in v.split("+")[1:]:
            if part == "notrim":
                cfg["distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_"] = None
            elif part == "noprof":
                cfg["distributed.worker.profile.enabled"] = False
            elif part == "slowtick":
                cfg["distributed.admin.tick.interval"] = "1s"
                cfg["distributed.worker.memory.monitor-interval"] = "1s"
                cfg["distributed.admin.system-monitor.interval"] = "5s"
            elif part == "raw":
                pass
            elif part == "nonanny":
                kw["worker_class"] = "distributed.Worker"
            else:
                raise SystemExit(part)
        if v.startswith("ours"):
            from ptv.batch import local_cluster
            if "notrim" in v:
                os.environ.pop("MALLOC_TRIM_THRESHOLD_", None)
                with dask.config.set({"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None}):
                    cluster = local_cluster(1)
            else:
                cluster = local_cluster(1)
        else:
          with dask.config.set(cfg):
            cluster = LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=":0",
                                   silence_logs=40, **kw)
        client = Client(cluster, set_as_default=False)
        client.run(bench_batch._warm, str(bench_batch.SAMPLE))

        print(v, "MALLOC_TRIM_THRESHOLD_ in the worker:", client.run(lambda: os.environ.get("MALLOC_TRIM_THRESHOLD_")),
              file=sys.stderr)
        closers += [client.close, cluster.close]

        def run(job, client=client, raw=raw):
            return client.submit(measured, job, raw=raw, pure=False).result()
        runners[v] = run

    results = {v: [] for v in runners}
    for r in range(args.rounds):
        order = list(runners) if r % 2 == 0 else list(runners)[::-1]
        for v in order:
            results[v].append(runners[v](job))
        print(f"round {r} load {os.getloadavg()[0]:.1f}", file=sys.stderr)
    import numpy as np
    base = "plain" if "plain" in results else list(results)[0]
    keys = ["wall", "utime", "stime", "th_utime", "th_stime", "minflt", "nivcsw", "nvcsw", "maxrss"]
    print(f"{'variant':26s}" + "".join(f"{k:>10s}" for k in keys) + f"{'cpu/base':>10s}{'wall/base':>10s}")
    bcpu = np.median([x["utime"] + x["stime"] for x in results[base]])
    bwall = np.median([x["wall"] for x in results[base]])
    for v, xs in results.items():
        med = {k: np.median([x[k] for x in xs]) for k in keys}
        cpu = np.median([x["utime"] + x["stime"] for x in xs])
        print(f"{v:26s}" + "".join(f"{med[k]:10.2f}" if k not in ("minflt", "nivcsw", "nvcsw") else f"{med[k]:10.0f}"
                                   for k in keys) + f"{cpu / bcpu:10.3f}{med['wall'] / bwall:10.3f}")
    for v, xs in results.items():
        names = {}
        for x in xs:
            for n, c in x["threads"].items():
                names.setdefault(n, []).append(c)
        print(f"{v}: CPU s per thread", {n: round(float(np.median(c)), 3) for n, c in names.items()
                                         if np.median(c) > 0.005})
    for c in closers:
        c()
    import shutil

    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
