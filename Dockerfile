# The image of the platform's processes (compose.yaml: recorder, aquifer,
# coordinator, building). The Zenoh router uses the official eclipse/zenoh image.
FROM python:3.11-slim

WORKDIR /app
COPY pyproject.toml README.md ./
COPY grid ./grid
COPY agents ./agents
COPY coordinator ./coordinator
COPY aquifer ./aquifer
RUN pip install --no-cache-dir .

ENV PYTHONUNBUFFERED=1
# every service sets its own command (python -m MODULE --connect tcp/router:7447 ...)
CMD ["python", "-m", "grid", "--help"]
