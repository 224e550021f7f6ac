# Sourced by scripts/demo.sh and scripts/demo-hopper.sh: check that `rehearsal` is on PATH,
# move a previous $DEMO_DIR aside to $DEMO_DIR.prev, make $DEMO_DIR, and define `step`.
#   demo_prepare MAKE_TARGET
demo_prepare() {
    if ! command -v rehearsal >/dev/null; then
        echo "demo: the rehearsal command is not on PATH; run 'make $1' (it installs into .venv)" >&2
        exit 2
    fi
    if [ -e "$DEMO_DIR" ]; then
        rm -rf "$DEMO_DIR.prev"
        mv "$DEMO_DIR" "$DEMO_DIR.prev"
        echo "demo: moved the previous $DEMO_DIR/ to $DEMO_DIR.prev/" >&2
    fi
    mkdir -p "$DEMO_DIR"
}
step() { printf '\n\033[1m== %s\033[0m\n' "$*" >&2; }
