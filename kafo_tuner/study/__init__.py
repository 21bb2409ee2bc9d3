"""One prediction and a sweep of them: the pipeline, the independent check, the decision, the cache, the dashboards."""
