#!/usr/bin/env python3
"""A third-party OPC UA client (asyncua) for the `ua` crate's tests.

Usage: ua_client.py COMMAND URL [options]

Commands (each prints JSON, one object per line; the last line is the result):
  gen-cert              make a self-signed client certificate (--cert, --key)
  endpoints             list the server's endpoints and user token types
  connect               open a session and close it: {"status": "Good"} or the error
  browse --path P ...   resolve browse paths (names in the cell's namespace,
                        separated by '/', from Objects) and browse Objects/DeviceSet
  read --node ID ...    read values by node id ("ns=2;s=Cell.State")
  watch --node ID (--until N | --rise N | --equals TEXT)
                        subscribe; print every data change; end when value >= N
                        (or >= the first value + N, or is TEXT)
  call --method NAME [--arg TEXT ...]
                        call a method of Objects/Cell (ns=...;s=Cell.NAME)
                        with string arguments
  hold --count N [--unactivated K]
                        open N sessions, one connection each (the first K
                        created but never activated), print
                        {"status": "Holding", "sessions": [...]}, keep them
                        until standard input closes, then close them

Security: --mode None|Sign|SignAndEncrypt (Basic256Sha256 unless None), with
--cert/--key for the client certificate; --user/--password for a user name
token, anonymous otherwise.

Exit codes: 0 done (an OPC UA refusal is a result, not a failure), 2 unexpected
error, 3 timed out waiting in `watch`.
"""

import argparse
import asyncio
import json
import sys
from pathlib import Path

from asyncua import Client, ua
from asyncua.crypto import security_policies

NAMESPACE_URI = "urn:tandem:cell"
CLIENT_URI = "urn:tandem:test-client"


def emit(obj):
    print(json.dumps(obj), flush=True)


def status_name(exc):
    """The OPC UA status name of an exception, or its class name."""
    if isinstance(exc, ua.UaStatusCodeError):
        return ua.StatusCode(exc.code).name
    return type(exc).__name__


def plain(value):
    if isinstance(value, float) and value != value:
        return None
    if isinstance(value, (bool, int, float, str)) or value is None:
        return value
    return str(value)


async def make_client(args):
    client = Client(args.url, timeout=args.timeout)
    client.application_uri = CLIENT_URI
    client.name = "Tandem test client"
    if args.mode != "None":
        if not args.cert or not args.key:
            raise SystemExit("--mode %s needs --cert and --key" % args.mode)
        await client.set_security(
            security_policies.SecurityPolicyBasic256Sha256,
            args.cert,
            args.key,
            mode=getattr(ua.MessageSecurityMode, args.mode),
        )
    if args.user:
        client.set_user(args.user)
        client.set_password(args.password or "")
    return client


async def gen_cert(args):
    client = Client("opc.tcp://127.0.0.1:4840/")
    client.application_uri = CLIENT_URI
    cert, key = await client.setup_self_signed_certificate(Path(args.key), Path(args.cert))
    emit({"cert": str(cert), "key": str(key)})


async def endpoints(args):
    client = Client(args.url, timeout=args.timeout)
    found = await client.connect_and_get_server_endpoints()
    emit(
        {
            "endpoints": [
                {
                    "url": e.EndpointUrl,
                    "mode": e.SecurityMode.name,
                    "policy": e.SecurityPolicyUri.rsplit("#", 1)[-1],
                    "tokens": [t.TokenType.name for t in e.UserIdentityTokens],
                }
                for e in found
            ]
        }
    )


async def with_session(args, body):
    client = await make_client(args)
    try:
        await client.connect()
    except Exception as exc:  # the refusal is the result
        emit({"status": status_name(exc), "error": str(exc)})
        return
    try:
        ns = await client.get_namespace_index(NAMESPACE_URI)
        await body(client, ns)
    finally:
        await client.disconnect()


async def connect(args):
    async def body(client, ns):
        emit({"status": "Good", "ns": ns})

    await with_session(args, body)


async def browse(args):
    async def body(client, ns):
        objects = client.nodes.objects
        found, missing = {}, []
        for path in args.path:
            names = ["%d:%s" % (ns, p) for p in path.split("/")]
            try:
                node = await objects.get_child(names)
                found[path] = node.nodeid.to_string()
            except ua.UaStatusCodeError:
                missing.append(path)
        tree = []

        async def walk(node, prefix, depth):
            for child in await node.get_children():
                name = (await child.read_browse_name()).Name
                tree.append(prefix + name)
                if depth < 8:
                    await walk(child, prefix + name + "/", depth + 1)

        for root in ("DeviceSet", "Cell"):
            try:
                start = await objects.get_child(["%d:%s" % (ns, root)])
            except ua.UaStatusCodeError:
                continue
            tree.append(root)
            await walk(start, root + "/", 1)
        top = [(await c.read_browse_name()).to_string() for c in await objects.get_children()]
        emit({"status": "Good", "ns": ns, "found": found, "missing": missing, "tree": tree, "objects": top})

    await with_session(args, body)


async def read(args):
    async def body(client, ns):
        values = {}
        for node_id in args.node:
            values[node_id] = plain(await client.get_node(node_id).read_value())
        emit({"status": "Good", "values": values})

    await with_session(args, body)


class Changes:
    def __init__(self):
        self.queue = asyncio.Queue()

    def datachange_notification(self, node, value, data):
        source = data.monitored_item.Value.SourceTimestamp
        self.queue.put_nowait({"value": plain(value), "source": source.isoformat() if source else None})


async def watch(args):
    async def body(client, ns):
        handler = Changes()
        sub = await client.create_subscription(args.interval, handler)
        await sub.subscribe_data_change(client.get_node(args.node[0]))
        values = []
        loop = asyncio.get_running_loop()
        deadline = loop.time() + args.wait
        while True:
            left = deadline - loop.time()
            if left <= 0:
                emit({"status": "Timeout", "values": values})
                sys.exit(3)
            try:
                change = await asyncio.wait_for(handler.queue.get(), left)
            except asyncio.TimeoutError:
                continue
            emit(change)
            values.append(change["value"])
            until = args.until
            if args.rise is not None and isinstance(values[0], (int, float)):
                until = values[0] + args.rise
            if args.equals is not None:
                if str(change["value"]) == args.equals:
                    break
            elif isinstance(change["value"], (int, float)) and change["value"] >= until:
                break
        await sub.delete()
        emit({"status": "Good", "values": values})

    await with_session(args, body)


async def call(args):
    async def body(client, ns):
        cell = client.get_node(ua.NodeId("Cell", ns))
        method = ua.NodeId("Cell." + args.method, ns)
        try:
            out = await cell.call_method(method, *[ua.Variant(a, ua.VariantType.String) for a in args.arg])
            emit({"status": "Good", "output": plain(out)})
        except ua.UaStatusCodeError as exc:
            emit({"status": status_name(exc), "error": str(exc)})

    await with_session(args, body)


async def hold(args):
    clients, sessions = [], []
    for i in range(args.count):
        client = await make_client(args)
        try:
            if i < args.unactivated:
                await client.connect_socket()
                await client.send_hello()
                await client.open_secure_channel()
                await client.create_session()
                sessions.append("Created")
            else:
                await client.connect()
                sessions.append("Good")
            clients.append(client)
        except Exception as exc:  # the refusal is the result
            sessions.append(status_name(exc))
            client.disconnect_socket()
    emit({"status": "Holding", "sessions": sessions})
    await asyncio.get_running_loop().run_in_executor(None, sys.stdin.read)
    for client in clients:
        await client.disconnect()
    emit({"status": "Good", "sessions": sessions})


COMMANDS = {
    "gen-cert": gen_cert,
    "hold": hold,
    "endpoints": endpoints,
    "connect": connect,
    "browse": browse,
    "read": read,
    "watch": watch,
    "call": call,
}


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("command", choices=sorted(COMMANDS))
    p.add_argument("url", nargs="?", default="opc.tcp://127.0.0.1:4840/")
    p.add_argument("--mode", choices=["None", "Sign", "SignAndEncrypt"], default="None")
    p.add_argument("--cert")
    p.add_argument("--key")
    p.add_argument("--user")
    p.add_argument("--password")
    p.add_argument("--path", action="append", default=[])
    p.add_argument("--node", action="append", default=[])
    p.add_argument("--method")
    p.add_argument("--arg", action="append", default=[], help="call: a string argument")
    p.add_argument("--count", type=int, default=1, help="hold: sessions to open")
    p.add_argument("--unactivated", type=int, default=0, help="hold: of those, never activated")
    p.add_argument("--until", type=float, default=1, help="watch: end when the value >= this")
    p.add_argument("--rise", type=float, help="watch: end when the value >= the first value + this")
    p.add_argument("--equals", help="watch: end when the value, as text, is this")
    p.add_argument("--interval", type=float, default=20, help="publishing interval (ms)")
    p.add_argument("--wait", type=float, default=30, help="how long watch waits (s)")
    p.add_argument("--timeout", type=float, default=10, help="request timeout (s)")
    args = p.parse_args()
    try:
        asyncio.run(COMMANDS[args.command](args))
    except SystemExit:
        raise
    except Exception as exc:
        print("ua_client.py %s: %s: %s" % (args.command, type(exc).__name__, exc), file=sys.stderr)
        import traceback

        traceback.print_exc()
        sys.exit(2)


if __name__ == "__main__":
    main()
