# One image for every robovie service; compose picks the entry point per service.
FROM python:3.11-slim
RUN apt-get update && apt-get install -y --no-install-recommends libusb-1.0-0 \
    && rm -rf /var/lib/apt/lists/*
WORKDIR /app
COPY pyproject.toml README.md LICENSE ./
COPY src ./src
COPY services ./services
RUN pip install --no-cache-dir -e .
ENV ROBOVIE_SERVICES_DIR=/app/services PYTHONUNBUFFERED=1
CMD ["robovie", "--help"]
