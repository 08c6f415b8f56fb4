# Sourced by the bracket scripts: `machine_line` prints the CPU and the boot time, since a
# restart can bring other hardware and a ratio only holds on one machine (docs/speed.md).
machine_line() {
    local cpu boot
    cpu=$(grep -m1 '^model name' /proc/cpuinfo 2>/dev/null | cut -d: -f2- | sed 's/^ *//')
    boot=$(uptime -s 2>/dev/null || echo unknown)
    echo "machine ${cpu:-unknown CPU}, $(nproc) cores, booted $boot"
}
