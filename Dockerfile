# kafo-tuner: same install as the README (editable install of the repository with its pinned deps).
FROM python:3.11-slim
WORKDIR /app
RUN apt-get update && apt-get install -y --no-install-recommends gcc g++ && rm -rf /var/lib/apt/lists/*
COPY . /app
RUN python -m pip install --no-cache-dir -e .
EXPOSE 8000
CMD ["kafo-tuner", "serve", "--host", "0.0.0.0", "--port", "8000"]
