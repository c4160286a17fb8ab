#!/usr/bin/env bash
# Install the pgvector extension into the local PostgreSQL server when it lacks it.
#
# Debian bookworm has no pgvector package for PostgreSQL 15, so this builds Debian's own pgvector
# source package (from the trixie suite, fetched with apt-get source through a private sources
# list that leaves the system's apt configuration alone) against postgresql-server-dev-<major>.
# The server is PGHOST:PGPORT (default 127.0.0.1:5432), user PGUSER, database PGDATABASE (default
# test), password PGPASSWORD when it needs one.
# Exit 0 when the server lists the extension at the end; otherwise one line on stderr and exit 1
# (.ci/run then stops: the pgvector tests must run in CI).
set -uo pipefail

export PGHOST=${PGHOST:-127.0.0.1} PGPORT=${PGPORT:-5432} PGUSER=${PGUSER:-postgres}
DB=${PGDATABASE:-test}
say() { echo "install-pgvector: $*"; }
die() { echo "install-pgvector: $*" >&2; exit 1; }
APT_GET=(env DEBIAN_FRONTEND=noninteractive apt-get -o DPkg::Lock::Timeout=300)

command -v psql >/dev/null || die "psql is not installed (apt-get install postgresql-client)"
command -v apt-get >/dev/null || die "no apt-get here: install pgvector for the server by hand"
available() {
    psql -d "$DB" -tAc "SELECT 1 FROM pg_available_extensions WHERE name = 'vector'" 2>/dev/null \
        | grep -q 1
}
psql -d "$DB" -tAc "SELECT 1" >/dev/null 2>&1 \
    || die "PostgreSQL does not answer at $PGHOST:$PGPORT (database $DB, user $PGUSER)"
if [ -z "${PGVECTOR_REBUILD:-}" ] && available; then say "pgvector is available already"; exit 0; fi
MAJOR=$(psql -d "$DB" -tAc "SHOW server_version_num" | cut -c1-2)
WORK=$(mktemp -d /tmp/pgvector-build.XXXXXX)
trap 'rm -rf "$WORK"' EXIT
{
    # the server headers, not pg_config (which other packages install too), say the dev package is in
    [ -f "/usr/include/postgresql/$MAJOR/server/postgres.h" ] \
        || "${APT_GET[@]}" install -y -q "postgresql-server-dev-$MAJOR" \
        || { "${APT_GET[@]}" update -q && "${APT_GET[@]}" install -y -q \
                "postgresql-server-dev-$MAJOR"; }
} >"$WORK/apt.log" 2>&1 \
    || die "could not install postgresql-server-dev-$MAJOR: $(tail -1 "$WORK/apt.log")"
mkdir -p "$WORK/lists/partial" "$WORK/src"
echo "deb-src [signed-by=/usr/share/keyrings/debian-archive-keyring.gpg] http://deb.debian.org/debian trixie main" \
    >"$WORK/sources.list"
APT=(-o "Dir::Etc::sourcelist=$WORK/sources.list" -o "Dir::Etc::sourceparts=-"
     -o "Dir::State::Lists=$WORK/lists" -o "APT::Get::List-Cleanup=0")
(cd "$WORK/src" && apt-get "${APT[@]}" update -q && apt-get "${APT[@]}" source --download-only pgvector) \
    >"$WORK/source.log" 2>&1 \
    || die "could not fetch Debian's pgvector source: $(tail -1 "$WORK/source.log")"
tar -xzf "$WORK"/src/pgvector_*.orig.tar.gz -C "$WORK/src" 2>"$WORK/tar.log" \
    || die "bad pgvector source archive: $(tail -1 "$WORK/tar.log")"
cd "$WORK"/src/pgvector-*/ || die "the pgvector source archive has no pgvector-* folder"
# OPTFLAGS="": no -march=native, so the library runs on any x86-64 of this kind.
make -j2 PG_CONFIG="/usr/lib/postgresql/$MAJOR/bin/pg_config" OPTFLAGS="" >"$WORK/make.log" 2>&1 \
    && make install PG_CONFIG="/usr/lib/postgresql/$MAJOR/bin/pg_config" >>"$WORK/make.log" 2>&1 \
    || die "building pgvector failed: $(grep -m1 -i error "$WORK/make.log" || tail -1 "$WORK/make.log")"
available || die "built and installed pgvector, but the server at $PGHOST:$PGPORT does not list it"
say "installed pgvector $(basename "$PWD" | sed 's/pgvector-//') for PostgreSQL $MAJOR"
