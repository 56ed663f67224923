# Create or refresh the project's virtual environment, then activate it.
#
#   . scripts/venv.sh        # from the repo root (or any folder): sets up .venv and activates it
#   bash scripts/venv.sh     # sets up .venv only
#
# Stages, one line each: create .venv (if absent or broken), pip install -r requirements.txt
# (skipped when .venv/.poem_stamp matches the hash of requirements.txt and the base Python),
# pip install --no-deps -e . (skipped when .venv/.poem_editable_stamp matches the hash of
# setup.py, setup.cfg and package.xml and poem_ros is installed). Idempotent; fast when nothing
# changed. Environment: PYTHON (base interpreter, default python3), POEM_VENV (default ROOT/.venv).
# Safe to source from a shell with or without `set -euo pipefail`: the work runs in a subshell.

_poem_venv_setup() (
    set -euo pipefail
    root=$1
    venv=$2
    py=${PYTHON:-python3}
    cd "$root"
    export PIP_NO_INPUT=1 PIP_DISABLE_PIP_VERSION_CHECK=1

    say() { echo "venv: $*"; }
    run_logged() {  # run quietly; show the log's tail if it fails
        local log="$venv/.poem_pip.log"
        if ! "$@" >"$log" 2>&1; then
            say "FAILED: $* (last lines of $log follow)" >&2
            tail -n 40 "$log" >&2
            return 1
        fi
    }

    base_version=$("$py" -c 'import sys; print(".".join(map(str, sys.version_info[:3])))')

    # 1. the venv itself: reuse it when its interpreter runs and has the same version as the base
    if [[ -x "$venv/bin/python" ]] &&
        venv_version=$("$venv/bin/python" -c 'import sys; print(".".join(map(str, sys.version_info[:3])))' 2>/dev/null) &&
        [[ "$venv_version" == "$base_version" ]]; then
        say "reusing $venv (python $venv_version)"
    else
        if [[ -e "$venv" ]]; then
            if [[ ! -f "$venv/pyvenv.cfg" ]]; then
                say "$venv exists and is not a virtual environment; refusing to replace it" >&2
                return 1
            fi
            say "recreating $venv (broken, or not python $base_version)"
            rm -rf "$venv"
        else
            say "creating $venv (python $base_version)"
        fi
        "$py" -m venv "$venv"
    fi

    # 2. pinned requirements, keyed on requirements.txt and the base Python version
    req_stamp="$(sha256sum requirements.txt | cut -d' ' -f1) python-$base_version"
    if [[ -f "$venv/.poem_stamp" && "$(cat "$venv/.poem_stamp")" == "$req_stamp" ]]; then
        say "requirements.txt unchanged, skipping pip install"
    else
        say "installing requirements.txt (quiet; a few minutes on a fresh venv)"
        rm -f "$venv/.poem_stamp" "$venv/.poem_editable_stamp"
        run_logged "$venv/bin/python" -m pip install -q -r requirements.txt
        echo "$req_stamp" >"$venv/.poem_stamp"
    fi

    # 3. the package itself, editable, keyed on the packaging files
    ed_stamp=$(cat setup.py setup.cfg package.xml | sha256sum | cut -d' ' -f1)
    if [[ -f "$venv/.poem_editable_stamp" && "$(cat "$venv/.poem_editable_stamp")" == "$ed_stamp" ]] &&
        "$venv/bin/python" -c 'import importlib.metadata as m; m.distribution("poem_ros")' 2>/dev/null; then
        say "poem_ros editable install up to date"
    else
        say "installing poem_ros (pip install --no-deps -e .)"
        run_logged "$venv/bin/python" -m pip install -q --no-deps --no-build-isolation -e .
        echo "$ed_stamp" >"$venv/.poem_editable_stamp"
    fi
    say "ready: $venv"
)

_poem_root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
_poem_venv=${POEM_VENV:-$_poem_root/.venv}
if [[ "${BASH_SOURCE[0]}" == "$0" ]]; then
    _poem_venv_setup "$_poem_root" "$_poem_venv"     # executed: exit status is the setup's
else
    # sourced: set up, then activate in the caller's shell
    if _poem_venv_setup "$_poem_root" "$_poem_venv"; then
        # shellcheck disable=SC1091
        . "$_poem_venv/bin/activate"
    else
        echo "venv: setup failed" >&2
        unset -f _poem_venv_setup
        unset _poem_root _poem_venv
        return 1
    fi
    unset -f _poem_venv_setup
    unset _poem_root _poem_venv
fi
