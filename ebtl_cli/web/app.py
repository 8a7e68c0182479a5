"""The `ebtl ui` web app (Flask): a read-only view of one results database.

Pages are rendered on the server (Jinja2 with autoescaping: every value from the database is
HTML-escaped, run names included) and charts are PNGs drawn by matplotlib
(:mod:`ebtl_core.analysis.runview`); no JavaScript. The store is opened read-only by the caller
(``Store.open(url, readonly=True)``) and only read here. Routes:

    /                           runs: filters (kind, status, method, env, name, tag), sortable columns
    /run/<id>                   one run: status, provenance, charts, evaluations, checkpoints, recipe
    /run/<id>/<chart>.png       evaluation | guidance | energy
    /reports/<i>/<path>         files of the i-th report folder given with --reports
"""
from __future__ import annotations

import fnmatch
import shlex
from datetime import datetime
from pathlib import Path
from typing import Any, Sequence

from flask import Flask, Response, abort, render_template, request, send_from_directory, url_for

RUN_COLUMNS = ["id", "name", "kind", "method", "env", "seed", "status", "current_step", "total_steps",
               "teacher_run_id", "created_at"]
#: the columns the runs table can be sorted by (query ``sort``), as shown
SORTABLE = {"id": "id", "name": "name", "kind": "kind", "method": "method", "env": "env", "seed": "seed",
            "status": "status", "steps": "current_step", "created": "created_at"}
CHARTS = ("evaluation", "guidance", "energy")
RUN_FIELDS = ["kind", "method", "env", "seed", "status", "stored_status", "current_step", "total_steps",
              "quantile", "tau", "device", "host", "pid", "created_at", "started_at", "finished_at",
              "heartbeat_at", "error"]
PROVENANCE_FIELDS = ["recipe_path", "recipe_hash", "command", "git_rev", "git_dirty"]
#: security headers of the app's own pages (reports are other files: served as they are)
CSP = "default-src 'none'; img-src 'self'; style-src 'self'; form-action 'self'; base-uri 'none'; frame-ancestors 'none'"


def _when(v) -> str:
    if v is None:
        return ""
    if isinstance(v, datetime):
        return v.strftime("%Y-%m-%d %H:%M:%S")
    return str(v)


def _num(v) -> str:
    if v is None or (isinstance(v, float) and v != v):
        return ""
    if isinstance(v, bool):
        return str(v)
    if isinstance(v, int):
        return f"{v:,}"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _sort_key(value):
    """None / NaN last, numbers before text, text case-insensitively."""
    if value is None or (isinstance(value, float) and value != value):
        return (2, 0, "")
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return (0, value, "")
    if isinstance(value, datetime):
        return (0, value.timestamp(), "")
    return (1, 0, str(value).lower())


def create_app(store, *, db_label: str, reports: Sequence[Path] = (), db_arg: str | None = None) -> Flask:
    """The app over an open (read-only) ``store``. ``db_label``: the database as people read it (a
    SQLite path, a masked URL); ``db_arg``: what to pass as ``--db`` in the commands a page suggests;
    ``reports``: folders of `ebtl report paper --out DIR` (or any folder of files) to link."""
    app = Flask(__name__)
    reports = [Path(p).resolve() for p in reports]

    from ebtl_core.store import StoreError

    def db_flag() -> str:
        return f" --db {shlex.quote(db_arg)}" if db_arg else ""

    @app.after_request
    def _headers(resp: Response) -> Response:
        resp.headers.setdefault("X-Content-Type-Options", "nosniff")
        resp.headers.setdefault("Referrer-Policy", "no-referrer")
        if not request.path.startswith("/reports/"):
            resp.headers.setdefault("Content-Security-Policy", CSP)
            resp.headers.setdefault("X-Frame-Options", "DENY")
        resp.headers.setdefault("Cache-Control", "no-store")   # runs change while they train
        return resp

    @app.context_processor
    def _globals() -> dict[str, Any]:
        return {"db_label": db_label, "num": _num, "when": _when, "reports": reports}

    @app.errorhandler(404)
    def _not_found(exc):
        return render_template("error.html", code=404, message=getattr(exc, "description", "not found")), 404

    @app.errorhandler(400)
    def _bad(exc):
        return render_template("error.html", code=400, message=getattr(exc, "description", "bad request")), 400

    @app.errorhandler(StoreError)
    def _store_error(exc):
        return render_template("error.html", code=500, message=str(exc).strip().splitlines()[0]), 500

    # ------------------------------------------------------------------ runs

    @app.get("/")
    def runs():
        args = request.args
        filters = {k: (args.get(k) or "").strip() or None for k in ("kind", "status", "method", "env")}
        name = (args.get("name") or "").strip()
        tag = (args.get("tag") or "").strip()
        tags = None
        if tag:
            from ebtl_core.store import parse_tag
            try:
                key, value = parse_tag(tag, bare=True)
            except StoreError as exc:
                abort(400, description=str(exc).strip().splitlines()[0])
            tags = {key: value}
        sort = args.get("sort") or "id"
        if sort not in SORTABLE:
            abort(400, description=f"cannot sort by {sort!r}; choose one of {', '.join(SORTABLE)}")
        desc = args.get("order") == "desc"
        everything = store.run_records(columns=["id", "name", "kind", "method", "env", "status"])
        try:
            records = store.run_records(**filters, columns=RUN_COLUMNS, tags=tags)
        except StoreError as exc:  # an unknown kind or status
            abort(400, description=str(exc).strip().splitlines()[0])
        if name:
            low = name.lower()
            glob = any(c in name for c in "*?[")
            records = [r for r in records
                       if (fnmatch.fnmatch(str(r["name"]).lower(), low) if glob else low in str(r["name"]).lower())]
        key = SORTABLE[sort]
        records.sort(key=lambda r: _sort_key(r[key]), reverse=desc)
        names = {r["id"]: r["name"] for r in everything}
        run_tags = store.tags_of([r["id"] for r in records]) if records else {}
        options = {
            "kind": ["teacher", "transfer"],
            "status": ["created", "running", "finished", "failed", "interrupted", "stale"],
            "method": sorted({r["method"] for r in everything if r["method"]}),
            "env": sorted({r["env"] for r in everything if r["env"]}),
        }
        counts: dict[str, int] = {}
        for r in everything:
            counts[r["status"]] = counts.get(r["status"], 0) + 1

        def sort_link(col: str) -> str:
            order = "asc" if (col != sort or desc) else "desc"
            return url_for("runs", **{**{k: v for k, v in args.items() if k not in ("sort", "order")},
                                      "sort": col, "order": order})

        return render_template("runs.html", records=records, filters=filters, name=name, tag=tag, tags=run_tags, options=options,
                               total=len(everything), counts=counts, names=names, sort=sort, desc=desc,
                               sort_link=sort_link)

    # ------------------------------------------------------------------ one run

    def _run(run_id: int) -> dict:
        try:
            return store.get_run(run_id)
        except StoreError:
            abort(404, description=f"no run {run_id} in {db_label}")

    @app.get("/run/<int:run_id>")
    def run(run_id: int):
        from ebtl_core.analysis.metrics import curve_auc, final_return, guidance_summary_of_counts
        from ebtl_core.analysis.runview import energy_summary
        from ebtl_core.provenance import platform_summary
        info = _run(run_id)
        tags = store.tags(run_id)
        evals = store.evaluations(run_id)
        ckpts = store.checkpoints(run_id)
        segments = store.segments(run_id)
        scores = store.energy_scores(run_id) if info["kind"] == "teacher" else []
        energy = energy_summary(scores) if len(scores) else None
        ood = store.ood_scores(run_id) if info["kind"] == "teacher" else None
        ood_summary = None
        if ood is not None and not ood.empty:
            fam = ood["familiar"].fillna(False).astype(bool)
            ood_summary = {"familiar": int(fam.sum()), "unfamiliar": int((~fam).sum()),
                           "mean_familiar": float(ood.loc[fam, "phi"].mean()) if fam.any() else None,
                           "mean_unfamiliar": float(ood.loc[~fam, "phi"].mean()) if (~fam).any() else None}
        guidance = None
        if info["kind"] == "transfer":
            counts = store.guidance_counts(run_id)
            if counts["recorded"]:
                guidance = guidance_summary_of_counts(counts)
        all_runs = store.run_records(columns=["id", "name", "kind", "method", "status", "teacher_run_id"])
        students = [r for r in all_runs if r["teacher_run_id"] == run_id]
        teacher = next((r for r in all_runs if r["id"] == info.get("teacher_run_id")), None)
        ref = shlex.quote(str(info["name"]))
        checkpoints = []
        for row in ckpts.to_dict("records"):
            path = Path(str(row["path"]))
            step = int(row["step"])
            checkpoints.append({
                "step": step, "path": str(path), "sha256": str(row["sha256"] or ""), "exists": path.is_file(),
                "render": f"ebtl render {ref} --step {step} --out {shlex.quote(f'run{run_id}-step{step}.gif')}{db_flag()}",
            })
        segs = [{"idx": s["idx"], "start_step": s["start_step"], "started_at": s["started_at"],
                 "git": (s["git_rev"] or "-") + (" (dirty)" if s["git_dirty"] else ""),
                 "platform": platform_summary(s["platform"] or {})} for s in segments]
        summary = None
        if not evals.empty:
            last = evals.sort_values("step").iloc[-1]
            success = last.get("success_rate")
            summary = {"auc": curve_auc(evals), "final": final_return(evals), "last_step": int(last["step"]),
                       "success": None if success is None or success != success else float(success)}
        charts = []
        if not evals.empty:
            charts.append(("evaluation", "evaluation return and success rate"))
        if info["kind"] == "transfer" and guidance is not None:
            charts.append(("guidance", "guidance over training and energy scores of visited states"))
        if info["kind"] == "teacher" and energy is not None:
            charts.append(("energy", "energy scores of the teacher's training states (and OOD set)"))
        fields = [(f, info.get(f)) for f in RUN_FIELDS
                  if info.get(f) is not None and not (f == "stored_status" and info.get(f) == info.get("status"))]
        provenance = [(f, info.get(f)) for f in PROVENANCE_FIELDS if info.get(f) is not None]
        commands = {"show": f"ebtl show run {ref}{db_flag()}"}
        if not ckpts.empty:
            commands["render"] = f"ebtl render {ref} --out {shlex.quote(f'run{run_id}.gif')}{db_flag()}"
        if info["status"] in ("failed", "interrupted", "stale"):
            commands["resume"] = f"ebtl resume {ref}{db_flag()}"
        return render_template("run.html", run=info, tags=tags, fields=fields, provenance=provenance, segments=segs,
                               evals=evals.to_dict("records"), checkpoints=checkpoints, energy=energy,
                               ood=ood_summary, guidance=guidance, students=students, teacher=teacher,
                               charts=charts, summary=summary, commands=commands)

    @app.get("/run/<int:run_id>/<chart>.png")
    def chart(run_id: int, chart: str):
        from ebtl_core.analysis import runview
        if chart not in CHARTS:
            abort(404, description=f"no chart {chart!r}; charts: {', '.join(CHARTS)}")
        info = _run(run_id)
        if chart == "evaluation":
            evals = store.evaluations(run_id)
            if evals.empty:
                abort(404, description=f"run {run_id} has no evaluations yet")
            png = runview.evaluation_chart(evals)
        elif chart == "guidance":
            steps = store.steps(run_id, ["phi", "guided", "familiar"])
            if steps.empty or not steps["guided"].notna().any():
                abort(404, description=f"run {run_id} recorded no guidance")
            png = runview.guidance_chart(store.metrics(run_id, "guided_fraction"), runview.guidance_over_training(steps),
                                         tau=info.get("tau"), tau_metric=store.metrics(run_id, "tau"))
        else:
            scores = store.energy_scores(run_id)
            if not len(scores):
                abort(404, description=f"run {run_id} has no stored energy scores")
            png = runview.energy_chart(scores, store.ood_scores(run_id), tau=info.get("tau"))
        return Response(png, mimetype="image/png")

    # ------------------------------------------------------------------ reports

    @app.get("/reports/<int:i>/")
    @app.get("/reports/<int:i>/<path:path>")
    def report_file(i: int, path: str = ""):
        if not 0 <= i < len(reports):
            abort(404, description=f"no report folder {i}")
        folder = reports[i]
        if not path:
            for entry in ("index.html", "report.md"):
                if (folder / entry).is_file():
                    return send_from_directory(folder, entry)
            files = sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file())
            return render_template("report_index.html", folder=folder, i=i, files=files)
        mimetype = "text/plain; charset=utf-8" if path.endswith(".md") else None
        return send_from_directory(folder, path, mimetype=mimetype)   # safe_join: nothing outside folder

    return app
