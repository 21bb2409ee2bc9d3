# kafo-tuner: same install as the README (editable install of the repository with its pinned deps).
#
# The container serves on 0.0.0.0, so it needs an API token and will not start without one:
#   docker run -e KAFO_API_TOKEN=... -e KAFO_ALLOWED_HOSTS=kafo.clinic.lan -p 8000:8000 kafo-tuner
# or, with a mounted secret (one token, or lines NAME:SHA256 from `kafo-tuner token NAME`):
#   docker run --mount type=bind,src=./tokens,dst=/run/secrets/kafo_api_token,readonly ... kafo-tuner
# (/run/secrets/kafo_api_token is read when KAFO_API_TOKEN and KAFO_API_TOKEN_FILE are both unset).
# KAFO_ALLOWED_HOSTS lists the names clients reach it by (Host header check). Jobs and results are in /data.
FROM python:3.11-slim
WORKDIR /app
RUN apt-get update && apt-get install -y --no-install-recommends gcc g++ && rm -rf /var/lib/apt/lists/*
COPY . /app
RUN python -m pip install --no-cache-dir -e . \
    && useradd --system --home-dir /data --create-home kafo
USER kafo
ENV XDG_DATA_HOME=/data KAFO_CACHE_DIR=/data/cache
VOLUME /data
EXPOSE 8000
CMD ["sh", "-c", "if [ -z \"$KAFO_API_TOKEN\" ] && [ -z \"$KAFO_API_TOKEN_FILE\" ] && [ -f /run/secrets/kafo_api_token ]; then export KAFO_API_TOKEN_FILE=/run/secrets/kafo_api_token; fi; echo \"kafo-tuner: token from ${KAFO_API_TOKEN_FILE:-the environment (KAFO_API_TOKEN)}\"; exec kafo-tuner serve --host 0.0.0.0 --port 8000"]
