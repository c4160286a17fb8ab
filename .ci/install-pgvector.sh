#!/usr/bin/env bash
# Install the pgvector extension into the local PostgreSQL server when it lacks it.
#
# Debian bookworm has no pgvector package for PostgreSQL 15, so this builds Debian's own pgvector
# source package (from the trixie suite, fetched with apt-get source through a private sources
# list that leaves the system's apt configuration alone) against postgresql-server-dev-<major>.
# Best effort: every failure prints one line and exits 0; graspdb then keeps its exact in-memory
# descriptor index on PostgreSQL too.
set -uo pipefail

PGHOST=${PGHOST:-127.0.0.1}
PGUSER=${PGUSER:-postgres}
DB=${PGDATABASE:-test}
say() { echo "install-pgvector: $*"; }

if ! command -v psql >/dev/null || ! command -v apt-get >/dev/null; then
    say "no psql or apt-get here; skipped"; exit 0
fi
available() {
    psql -h "$PGHOST" -U "$PGUSER" -d "$DB" -tAc \
        "SELECT 1 FROM pg_available_extensions WHERE name = 'vector'" 2>/dev/null | grep -q 1
}
if ! psql -h "$PGHOST" -U "$PGUSER" -d "$DB" -tAc "SELECT 1" >/dev/null 2>&1; then
    say "PostgreSQL does not answer at $PGHOST; skipped"; exit 0
fi
if [ -z "${PGVECTOR_REBUILD:-}" ] && available; then say "pgvector is available already"; exit 0; fi
MAJOR=$(psql -h "$PGHOST" -U "$PGUSER" -d "$DB" -tAc "SHOW server_version_num" | cut -c1-2)
WORK=$(mktemp -d /tmp/pgvector-build.XXXXXX)
trap 'rm -rf "$WORK"' EXIT
{
    # the server headers, not pg_config (which other packages install too), say the dev package is in
    [ -f "/usr/include/postgresql/$MAJOR/server/postgres.h" ] \
        || DEBIAN_FRONTEND=noninteractive apt-get install -y -q "postgresql-server-dev-$MAJOR" \
        || { apt-get update -q && DEBIAN_FRONTEND=noninteractive apt-get install -y -q \
                "postgresql-server-dev-$MAJOR"; }
} >"$WORK/apt.log" 2>&1 || { say "could not install postgresql-server-dev-$MAJOR; skipped"; exit 0; }
mkdir -p "$WORK/lists/partial" "$WORK/src"
echo "deb-src [signed-by=/usr/share/keyrings/debian-archive-keyring.gpg] http://deb.debian.org/debian trixie main" \
    >"$WORK/sources.list"
APT=(-o "Dir::Etc::sourcelist=$WORK/sources.list" -o "Dir::Etc::sourceparts=-"
     -o "Dir::State::Lists=$WORK/lists" -o "APT::Get::List-Cleanup=0")
(cd "$WORK/src" && apt-get "${APT[@]}" update -q && apt-get "${APT[@]}" source --download-only pgvector) \
    >"$WORK/source.log" 2>&1 || { say "could not fetch Debian's pgvector source; skipped"; exit 0; }
tar -xzf "$WORK"/src/pgvector_*.orig.tar.gz -C "$WORK/src" || { say "bad source archive"; exit 0; }
cd "$WORK"/src/pgvector-*/ || exit 0
# OPTFLAGS="": no -march=native, so the library runs on any x86-64 of this kind.
if make -j2 PG_CONFIG="/usr/lib/postgresql/$MAJOR/bin/pg_config" OPTFLAGS="" >"$WORK/make.log" 2>&1 \
    && make install PG_CONFIG="/usr/lib/postgresql/$MAJOR/bin/pg_config" >>"$WORK/make.log" 2>&1; then
    available && say "installed pgvector $(basename "$PWD" | sed 's/pgvector-//') for PostgreSQL $MAJOR" \
        || say "built pgvector but the server does not list it"
else
    say "building pgvector failed (see the make output below); skipped"; tail -5 "$WORK/make.log"
fi
exit 0
