#!/bin/sh
# The report test renders report.html in headless Chromium (Debian's package).
# Install it when we are root on Debian/Ubuntu; otherwise the test skips and says why.
command -v chromium >/dev/null 2>&1 && exit 0
if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
    echo "installing chromium for the report rendering test…"
    (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null) \
        || echo "could not install chromium: the report rendering test will be skipped" >&2
else
    echo "chromium not found (sudo apt-get install -y chromium): the report rendering test will be skipped" >&2
fi
exit 0
