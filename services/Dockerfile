# One image for every robovie process in compose.yaml: the services, the simulator, the
# credentials' init and (where eclipse/zenoh cannot be pulled) the router. compose picks
# the command per service. The base is a variable: python:3.11-slim on the lab PC, any
# Debian with python3 (>= 3.11), python3-venv and libusb-1.0-0 elsewhere
# (scripts/compose-check builds one with mmdebstrap).
ARG ROBOVIE_BASE_IMAGE=python:3.11-slim
FROM ${ROBOVIE_BASE_IMAGE}
# libusb for pyusb (the real robot); a base that already has it skips apt.
RUN if ! ls /usr/lib/*/libusb-1.0.so.0 /lib/*/libusb-1.0.so.0 >/dev/null 2>&1; then \
      apt-get update && apt-get install -y --no-install-recommends libusb-1.0-0 \
      && rm -rf /var/lib/apt/lists/*; fi
# A virtualenv: python:3.11-slim and a Debian python3 (which refuses system-wide pip, PEP 668) alike.
RUN python3 -m venv /opt/robovie
ENV PATH=/opt/robovie/bin:$PATH PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
WORKDIR /build
# The dependencies first, in their own layer: a change of the code does not download them again.
COPY pyproject.toml ./
RUN python -c "import tomllib; d = tomllib.load(open('pyproject.toml', 'rb')); \
print('\n'.join(d['project']['dependencies'] + d['build-system']['requires']))" > requirements.txt \
    && pip install -r requirements.txt
COPY README.md LICENSE ./
COPY src ./src
COPY services ./services
# Non-editable: the package carries its configs (stages/defaults/) and the services' shells
# (<prefix>/share/robovie-stab/services, pyproject's data-files); nothing reads /build after this.
RUN pip install --no-deps --no-build-isolation . && cd / && rm -rf /build \
    && python -c "import robovie.cli.up as l; assert (l.SERVICES_DIR / 'fusion' / 'main.py').is_file(), l.SERVICES_DIR" \
    && python -c "import robovie.jit as jit; jit.warm()"   # every compiled kernel cached in the image (robovie/jit.py)
WORKDIR /
CMD ["robovie", "--help"]
