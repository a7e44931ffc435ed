# The dashboard and rig server in a container: `quartercar serve` on 0.0.0.0:8000, runs
# stored in /data.
#
#   docker build -t quartercar .
#   docker run -e QUARTERCAR_TOKEN=… -v quartercar-data:/data -p 8000:8000 --cap-add SYS_NICE quartercar
#
# The token is not part of the image. The server refuses to bind a non-loopback address
# without one, so a container started without QUARTERCAR_TOKEN (at least 16 characters)
# exits at once with code 2 and the line "refusing to bind 0.0.0.0: a non-loopback address
# needs an operator token".
FROM python:3.11-slim

WORKDIR /app
COPY . .

# The README's set-up (scripts/venv.sh): a venv in .venv with the project installed into
# it, and the dashboard's npm package (uPlot, from its lock file) in frontend/node_modules.
RUN apt-get update && apt-get install -y --no-install-recommends nodejs npm \
 && rm -rf /var/lib/apt/lists/*
RUN python -m venv .venv \
 && .venv/bin/python -m pip install --no-cache-dir --upgrade pip \
 && .venv/bin/python -m pip install --no-cache-dir -e . \
 && cd frontend && npm ci --no-audit --no-fund
ENV PATH="/app/.venv/bin:$PATH" PYTHONUNBUFFERED=1

# Compile the simulator once now, so that numba's cache (next to the source) is in the image
# and a new container does not spend its first tens of seconds compiling; on a host with
# another CPU numba compiles again, which is only slower.
RUN quartercar simulate --preset bump-lqr-actuator > /dev/null

VOLUME /data
EXPOSE 8000

# Runs as root in the container: the loop asks for SCHED_FIFO, which needs CAP_SYS_NICE
# (docker run --cap-add SYS_NICE); without it the loop runs at normal priority and
# /api/stats says "realtime_priority": false. One uvicorn worker (the rig is its state).
CMD ["quartercar", "serve", "--host", "0.0.0.0", "--port", "8000", "--data", "/data"]
