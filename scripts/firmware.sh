#!/usr/bin/env bash
# Firmware images under QEMU: generate data on the host, build the Cortex-M4F, Cortex-M0 and
# RISC-V images, run both (with a timeout), fail loudly on any mismatch, and print `bench` JSON lines
# with exact instruction counts (QEMU TCG plugin, firmware/plugin/icount.c) and sizes.
# See docs/EMBEDDED.md. Usage: scripts/firmware.sh [SEED]
# FW_MODEL=FILE.cop: the images run that model (e.g. models/1o_10b_vs_1r.cop, the shipped one)
# instead of fw-gen's random model of the same size; the goldens are recorded with it.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD
SEED=${1:-12648430}
export CARGO_TARGET_DIR=${FW_TARGET_DIR:-$ROOT/target-fw}
QEMU_TIMEOUT=${QEMU_TIMEOUT:-300}
DATA=$ROOT/firmware/data
CM4=thumbv7em-none-eabihf
RV=riscv32imac-unknown-none-elf
M0=thumbv6m-none-eabi

die() { echo "firmware.sh: FAIL: $*" >&2; exit 1; }

echo "== firmware: tools"
if ! command -v qemu-system-arm >/dev/null || ! command -v qemu-system-riscv32 >/dev/null; then
  echo "installing QEMU"
  apt-get update -qq
  apt-get install -y --no-install-recommends qemu-system-arm qemu-system-misc
fi
rustup target add "$CM4" "$RV" "$M0" >/dev/null
rustup component add llvm-tools >/dev/null 2>&1 || true
LLVM_BIN="$(rustc --print sysroot)/lib/rustlib/$(rustc -vV | awk '/^host:/{print $2}')/bin"
SIZE=$LLVM_BIN/llvm-size
NM=$LLVM_BIN/llvm-nm
[ -x "$SIZE" ] || die "llvm-size not found under $LLVM_BIN (rustup component add llvm-tools)"

PLUGIN=""
if command -v cc >/dev/null; then
  mkdir -p "$CARGO_TARGET_DIR"
  cc -O2 -shared -fPIC -fvisibility=hidden -Wall -Wextra -Werror \
    -o "$CARGO_TARGET_DIR/icount.so" firmware/plugin/icount.c || die "building the QEMU plugin"
  PLUGIN=$CARGO_TARGET_DIR/icount.so
else
  echo "no C compiler: exact instruction counts skipped (in-image counters only)"
fi

echo "== firmware: host data (seed $SEED)"
if [ -n "${FW_MODEL:-}" ]; then
  echo "model: $FW_MODEL"
  cargo run --quiet --release --manifest-path firmware/Cargo.toml -p fw-gen -- "$DATA" "$SEED" "$(realpath "$FW_MODEL")"
else
  cargo run --quiet --release --manifest-path firmware/Cargo.toml -p fw-gen -- "$DATA" "$SEED"
fi

echo "== firmware: build images"
cargo build --quiet --release --manifest-path firmware/Cargo.toml -p fw-cm4 --target "$CM4"
cargo build --quiet --release --manifest-path firmware/Cargo.toml -p fw-rv32 --target "$RV"
CM4_ELF=$CARGO_TARGET_DIR/$CM4/release/fw-cm4
RV_ELF=$CARGO_TARGET_DIR/$RV/release/fw-rv32

# run NAME ELF QEMU-ARGS...: runs the image, checks exit code 0 and "ok":true in its JSON line,
# then (with the plugin) reruns it to print exact per-region instruction counts.
run() {
  local name=$1 elf=$2
  shift 2
  local out rc=0
  out=$(timeout "$QEMU_TIMEOUT" "$@" -nographic -semihosting-config enable=on,target=native \
    -icount shift=0 -kernel "$elf") || rc=$?
  echo "$out"
  [ "$rc" -eq 0 ] || die "$name image exited with $rc (mismatch, panic or timeout)"
  grep -q '"ok":true' <<<"$out" || die "$name image did not report ok"
  # Flash = code (.text and the other executable sections) + .rodata (the embedded model and
  # test data live there) + .data initializers; the embedded data files are listed apart.
  local code rodata data bss embedded
  read -r code rodata data bss < <("$SIZE" -A -d "$elf" | awk '
    $1==".vector_table"||$1==".text"||$1==".init"||$1==".trap"{c+=$2} $1==".rodata"{r+=$2}
    $1==".data"{d+=$2} $1==".bss"||$1==".uninit"{b+=$2} END{print c+0, r+0, d+0, b+0}')
  embedded=$(cat "$DATA"/dot.bin "$DATA"/bench.bin "$DATA"/episode.bin "$DATA"/model.cop | wc -c)
  echo "{\"bench\":\"firmware_size\",\"image\":\"$name\",\"flash_bytes\":$((code + rodata + data)),\"code_bytes\":$code,\"rodata_bytes\":$rodata,\"embedded_data_bytes\":$embedded,\"model_file_bytes\":$(wc -c <"$DATA"/model.cop),\"ram_static_bytes\":$((data + bss))}"
  if [ -n "$PLUGIN" ]; then
    local mark log
    mark=$("$NM" "$elf" | awk '$3=="cop_mark"{print $1}')
    [ -n "$mark" ] || die "$name: no cop_mark symbol"
    log=$(mktemp)
    timeout "$QEMU_TIMEOUT" "$@" -nographic -semihosting-config enable=on,target=native \
      -icount shift=0 -plugin "$PLUGIN,mark=0x$mark" -d plugin -D "$log" -kernel "$elf" \
      >/dev/null || die "$name image failed under the plugin"
    # Marks come in pairs: region 0 is the empty calibration region, then the regions listed
    # in the image's "regions" field, in order, then per recorded agent one Agent::new region
    # followed by its step regions.
    local regions records steps
    regions=$(sed -n 's/.*"regions":"\([^"]*\)".*/\1/p' <<<"$out")
    records=$(sed -n 's/.*"records":\([0-9]*\).*/\1/p' <<<"$out")
    steps=$(sed -n 's/.*"agent_steps":\([0-9]*\).*/\1/p' <<<"$out")
    awk -v name="$name" -v regions="$regions" -v spr=$((steps / records)) '
      /^icount-mark/ { m[n++] = $2 }
      /^icount-total/ { total = $2 }
      END {
        if (n % 2 != 0 || n < 2) { print "odd number of marks" > "/dev/stderr"; exit 1 }
        cal = m[1] - m[0]
        k = split(regions, r, ",")
        printf "{\"bench\":\"firmware_icount\",\"image\":\"%s\",\"method\":\"tcg-plugin-exact\",\"total_instr\":%d", name, total
        for (i = 1; i < n / 2; i++) {
          d = m[2 * i + 1] - m[2 * i] - cal
          if (i <= k) { printf ",\"%s_instr\":%d", r[i], d; continue }
          if ((i - k - 1) % (spr + 1) == 0) { init = d; continue }
          steps++; ssum += d; if (d > smax) smax = d; if (smin == "" || d < smin) smin = d
        }
        printf ",\"init_instr\":%d", init
        if (steps > 0) printf ",\"steps\":%d,\"step_instr_mean\":%.1f,\"step_instr_min\":%d,\"step_instr_max\":%d", steps, ssum / steps, smin, smax
        print "}"
      }' "$log" || die "$name: could not parse plugin output"
    rm -f "$log"
  fi
}

echo "== firmware: Cortex-M4F (mps2-an386)"
run cm4 "$CM4_ELF" qemu-system-arm -cpu cortex-m4 -machine mps2-an386
echo "== firmware: RISC-V rv32imac (virt)"
run rv32 "$RV_ELF" qemu-system-riscv32 -machine virt -bios none
# The same Cortex-M4F image with the model as generated Rust source (fw-cm4 feature
# `generated`: build.rs runs codegen::build::embed on $DATA/model.cop) instead of the parsed
# file; it must match the same golden outputs. Then the plain image is rebuilt so fw-cm4 is the
# parsed one again.
echo "== firmware: Cortex-M4F, model from generated source"
cargo build --quiet --release --manifest-path firmware/Cargo.toml -p fw-cm4 --target "$CM4" \
  --features generated
CM4_GEN_ELF=$CARGO_TARGET_DIR/$CM4/release/fw-cm4-generated
cp "$CM4_ELF" "$CM4_GEN_ELF"
run cm4-generated "$CM4_GEN_ELF" qemu-system-arm -cpu cortex-m4 -machine mps2-an386
cargo build --quiet --release --manifest-path firmware/Cargo.toml -p fw-cm4 --target "$CM4"
# Likewise the RISC-V image with the model as generated source (fw-rv32 feature `generated`),
# run under the same QEMU flags and plugin as the rv32 run; then the parsed one is rebuilt.
echo "== firmware: RISC-V rv32imac, model from generated source"
cargo build --quiet --release --manifest-path firmware/Cargo.toml -p fw-rv32 --target "$RV" \
  --features generated
RV_GEN_ELF=$CARGO_TARGET_DIR/$RV/release/fw-rv32-generated
cp "$RV_ELF" "$RV_GEN_ELF"
run rv32-generated "$RV_GEN_ELF" qemu-system-riscv32 -machine virt -bios none
cargo build --quiet --release --manifest-path firmware/Cargo.toml -p fw-rv32 --target "$RV"
# The Cortex-M0 image (nRF51822 of the BBC micro:bit: no DSP instructions, no FPU, 16 KB RAM)
# has only the generated-source model path (the parser's transient stack does not fit 16 KB,
# docs/EMBEDDED.md); it must match the same golden outputs.
echo "== firmware: Cortex-M0 (microbit), model from generated source"
cargo build --quiet --release --manifest-path firmware/Cargo.toml -p fw-m0 --target "$M0"
run m0 "$CARGO_TARGET_DIR/$M0/release/fw-m0" qemu-system-arm -machine microbit
echo "== firmware: codegen report of the model"
cargo run --quiet --manifest-path codegen/Cargo.toml --bin cop-codegen -- report --model "$DATA/model.cop" --json \
  | sed 's/^{/{"bench":"codegen_report",/'

echo "firmware OK"
