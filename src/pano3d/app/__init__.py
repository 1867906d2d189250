"""`pano3d app`: the interactive web app (optional extra `pano3d[app]`: gradio).

Modules without gradio (unit-testable alone): `config` (limits, host, models), `sessions` (a
temporary folder per browser tab), `uploads` (limits checked before decoding), `models`,
`reconstruct` and `query` (the library calls of `pano3d predict` / `pano3d query`), `results`
(tables, images, the zip). With gradio: `ui` (the page) and `server` (FastAPI + uvicorn).
"""
