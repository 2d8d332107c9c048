"""A log-log line plot written as SVG by hand (no matplotlib).

    plot(path, series, title, xlabel, ylabel)
    series: list of dict(label, points [(x, y), ...], color, dash (bool), marker (bool))
"""

import math

PALETTE = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#17becf", "#8c564b", "#e377c2"]


def _esc(s):
    return str(s).replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")


def _decades(lo, hi):
    a, b = math.floor(math.log10(lo)), math.ceil(math.log10(hi))
    if a == b:
        b += 1
    return a, b


def _fmt(e):
    v = 10.0 ** e
    if -3 <= e <= 3:
        return f"{v:g}"
    return f"1e{e}"


def plot(path, series, title, xlabel, ylabel, width=820, height=560, hlines=(), vlines=()):
    pts = [p for s in series for p in s["points"] if p[0] > 0 and p[1] > 0]
    xs = [p[0] for p in pts] + [v for v, _ in vlines]
    ys = [p[1] for p in pts] + [v for v, _ in hlines]
    xa, xb = _decades(min(xs), max(xs))
    ya, yb = _decades(min(ys), max(ys))
    L, R, T, B = 80, 200, 50, 60
    pw, ph = width - L - R, height - T - B

    def X(x):
        return L + (math.log10(x) - xa) / (xb - xa) * pw

    def Y(y):
        return T + ph - (math.log10(y) - ya) / (yb - ya) * ph

    out = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" '
           f'viewBox="0 0 {width} {height}" font-family="sans-serif" font-size="12">',
           f'<rect x="0" y="0" width="{width}" height="{height}" fill="white"/>',
           f'<text x="{L + pw / 2}" y="28" text-anchor="middle" font-size="15">{_esc(title)}</text>']
    # grid and ticks
    for e in range(xa, xb + 1):
        for m in range(1, 10):
            v = m * 10.0 ** e
            if e == xb and m > 1:
                break
            x = X(v)
            major = m == 1
            out.append(f'<line x1="{x:.1f}" y1="{T}" x2="{x:.1f}" y2="{T + ph}" '
                       f'stroke="{"#ccc" if major else "#eee"}" stroke-width="1"/>')
            out.append(f'<line x1="{x:.1f}" y1="{T + ph}" x2="{x:.1f}" y2="{T + ph + (6 if major else 3)}" stroke="black"/>')
            if major:
                out.append(f'<text x="{x:.1f}" y="{T + ph + 20}" text-anchor="middle">{_fmt(e)}</text>')
    for e in range(ya, yb + 1):
        for m in range(1, 10):
            v = m * 10.0 ** e
            if e == yb and m > 1:
                break
            y = Y(v)
            major = m == 1
            out.append(f'<line x1="{L}" y1="{y:.1f}" x2="{L + pw}" y2="{y:.1f}" '
                       f'stroke="{"#ccc" if major else "#eee"}" stroke-width="1"/>')
            out.append(f'<line x1="{L - (6 if major else 3)}" y1="{y:.1f}" x2="{L}" y2="{y:.1f}" stroke="black"/>')
            if major:
                out.append(f'<text x="{L - 9}" y="{y + 4:.1f}" text-anchor="end">{_fmt(e)}</text>')
    out.append(f'<rect x="{L}" y="{T}" width="{pw}" height="{ph}" fill="none" stroke="black"/>')
    out.append(f'<text x="{L + pw / 2}" y="{height - 15}" text-anchor="middle">{_esc(xlabel)}</text>')
    out.append(f'<text x="20" y="{T + ph / 2}" text-anchor="middle" '
               f'transform="rotate(-90 20 {T + ph / 2})">{_esc(ylabel)}</text>')
    for v, lab in vlines:
        out.append(f'<line x1="{X(v):.1f}" y1="{T}" x2="{X(v):.1f}" y2="{T + ph}" stroke="#888" '
                   f'stroke-dasharray="2,3"/><text x="{X(v) + 3:.1f}" y="{T + 12}" fill="#666">{_esc(lab)}</text>')
    for v, lab in hlines:
        out.append(f'<line x1="{L}" y1="{Y(v):.1f}" x2="{L + pw}" y2="{Y(v):.1f}" stroke="#888" '
                   f'stroke-dasharray="2,3"/><text x="{L + 4}" y="{Y(v) - 3:.1f}" fill="#666">{_esc(lab)}</text>')
    # series
    for i, s in enumerate(series):
        col = s.get("color") or PALETTE[i % len(PALETTE)]
        p = sorted([q for q in s["points"] if q[0] > 0 and q[1] > 0])
        if not p:
            continue
        d = " ".join(f"{X(x):.1f},{Y(y):.1f}" for x, y in p)
        dash = ' stroke-dasharray="6,4"' if s.get("dash") else ""
        out.append(f'<polyline points="{d}" fill="none" stroke="{col}" stroke-width="2"{dash}/>')
        for x, y in p:
            if s.get("dash"):
                out.append(f'<rect x="{X(x) - 3:.1f}" y="{Y(y) - 3:.1f}" width="6" height="6" fill="white" stroke="{col}"/>')
            else:
                out.append(f'<circle cx="{X(x):.1f}" cy="{Y(y):.1f}" r="3" fill="{col}"/>')
    # legend
    ly = T + 5
    for i, s in enumerate(series):
        col = s.get("color") or PALETTE[i % len(PALETTE)]
        dash = ' stroke-dasharray="6,4"' if s.get("dash") else ""
        y = ly + 18 * i
        out.append(f'<line x1="{L + pw + 15}" y1="{y + 6}" x2="{L + pw + 45}" y2="{y + 6}" stroke="{col}" '
                   f'stroke-width="2"{dash}/>')
        out.append(f'<text x="{L + pw + 50}" y="{y + 10}">{_esc(s["label"])}</text>')
    out.append("</svg>")
    with open(path, "w") as fh:
        fh.write("\n".join(out) + "\n")
